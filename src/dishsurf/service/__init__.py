"""The observatory service: epochs archived exactly once, strokes handed off under control.

Modules, in the order the data flows:

* :mod:`~dishsurf.service.settings`: one TOML file names the folders, the database,
  the limits and the keys;
* :mod:`~dishsurf.service.archive`: the database schema (SQLAlchemy Core, migrated by
  alembic) and the content-addressed product folders;
* :mod:`~dishsurf.service.ingest`: the inbox watcher and the worker that measures
  each received epoch once;
* :mod:`~dishsurf.service.audit`: the HMAC-chained audit log;
* :mod:`~dishsurf.service.handoff`: stroke sets proposed, dry-run, applied, verified
  and rolled back; :mod:`~dishsurf.service.sim_controller`, a simulated surface
  controller; :mod:`~dishsurf.service.strokes_document`, the ``dishsurf-strokes/1``
  document, and :mod:`~dishsurf.service.adapters`, which carry it to a controller
  (file drop, REST pull);
* :mod:`~dishsurf.service.api`: the HTTP routes and role tokens.

See docs/service.md.
"""
