"""The service's settings: one TOML file, every path, limit and key in one place.

Example (every key but ``root`` has a default)::

    root = "/data/dishsurf"              # archive root: epochs, products, database
    inbox = "/data/inbox"                # default: ROOT/inbox
    database_url = "sqlite:///..."       # default: SQLite ROOT/archive.sqlite; or
                                         # "postgresql+psycopg://USER@HOST/DATABASE"
    audit_key_file = "/etc/dishsurf/audit.key"   # default: ROOT/audit.key (made once)
    poll_interval_s = 1.0
    settle_s = 60.0                      # a folder whose files do not check is refused
                                         # once it stayed so this long
    max_attempts = 5                     # a worker that dies this often on an epoch
                                         # rejects it
    host = "127.0.0.1"
    port = 8750
    audit_anchor_file = "/var/lib/dishsurf-anchor/audit.anchor"  # default: ROOT/audit.anchor
    controller = "none"                  # "simulated", "file-drop", "rest-pull" or "none"
    telescope = "generic-small"          # the controller's actuators (a preset or a file)
    controller_folder = "/data/outbox"   # documents and acknowledgements; default ROOT/outbox
    raw_cap_bytes = 500_000_000_000     # the epochs' frames deleted, oldest first, above
                                         # this size (products kept); default: no cap

    [handoff]
    max_step_mm = 2.0
    max_neighbour_difference_mm = 3.0
    expiry_s = 600.0
    elevation_window_deg = 2.0
    verify_tolerance_mm = 0.02
    travel_min_mm = -15.0
    travel_max_mm = 15.0
    lock_timeout_s = 300.0

Relative paths are taken from the settings file's folder.
"""

from __future__ import annotations

import math
import os
import secrets
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from dishsurf.errors import InputError

__all__ = ["CONTROLLERS", "HandoffSettings", "Settings", "load_settings"]

#: The controllers ``dishsurf serve`` can connect (settings ``controller``).
CONTROLLERS = ("none", "simulated", "file-drop", "rest-pull")


@dataclass(frozen=True)
class HandoffSettings:
    """The limits of the stroke hand-off, SI.

    Attributes
    ----------
    max_step_m : float
        Largest stroke of one actuator in one apply.
    max_neighbour_difference_m : float
        Largest position difference of two actuators of one panel.
    expiry_s : float
        Lifetime of a proposal.
    elevation_window_rad : float
        Half-width of the elevation window a set is valid in.
    verify_tolerance_m : float
        Largest difference between commanded and indicated positions that verifies.
    travel_min_m, travel_max_m : float
        The actuators' travel.
    lock_timeout_s : float
        How long the control lock stays with its holder after a command.
    """

    max_step_m: float = 2.0e-3
    max_neighbour_difference_m: float = 3.0e-3
    expiry_s: float = 600.0
    elevation_window_rad: float = 0.034906585039886591  # 2 deg
    verify_tolerance_m: float = 2.0e-5
    travel_min_m: float = -15.0e-3
    travel_max_m: float = 15.0e-3
    lock_timeout_s: float = 300.0


@dataclass(frozen=True)
class Settings:
    """The service's settings (see the module docstring for the file).

    Attributes
    ----------
    root : Path
        Archive root.
    inbox : Path
    database_url : str
    audit_key_file : Path
    poll_interval_s, settle_s : float
    max_attempts : int
    host : str
    port : int
    tokens_file : Path
        Role tokens' digests (:mod:`dishsurf.service.tokens`).
    max_body_bytes : int
    rate_per_minute : int
        Requests a client may make in a minute before 429.
    audit_anchor_file : Path
        Where the audit chain's head is anchored, outside the database.
    controller : str
        One of :data:`CONTROLLERS`.
    telescope : str or None
        Preset or file naming the controller's actuators (needed with a controller).
    controller_folder : Path
        The stroke documents' folder (``file-drop``, ``rest-pull``).
    raw_cap_bytes : int or None
        Size cap of the epochs' frames, bytes (:mod:`dishsurf.service.retention`);
        None: no cap.
    handoff : HandoffSettings
    """

    root: Path
    inbox: Path
    database_url: str
    audit_key_file: Path
    tokens_file: Path
    poll_interval_s: float = 1.0
    settle_s: float = 60.0
    max_attempts: int = 5
    host: str = "127.0.0.1"
    port: int = 8750
    max_body_bytes: int = 1 << 20
    rate_per_minute: int = 600
    audit_anchor_file: Path | None = None
    controller: str = "none"
    telescope: str | None = None
    controller_folder: Path | None = None
    raw_cap_bytes: int | None = None
    handoff: HandoffSettings = field(default_factory=HandoffSettings)

    @classmethod
    def for_root(cls, root, **overrides):
        """Settings with every default under ``root`` (tests, a first start).

        Parameters
        ----------
        root : str or Path
            Archive root.
        **overrides
            Any field.
        """
        root = Path(root)
        base = {
            "root": root,
            "inbox": root / "inbox",
            "database_url": f"sqlite:///{root / 'archive.sqlite'}",
            "audit_key_file": root / "audit.key",
            "tokens_file": root / "tokens.toml",
            "audit_anchor_file": root / "audit.anchor",
            "controller_folder": root / "outbox",
        }
        out = cls(**{**base, **overrides})
        if out.controller not in CONTROLLERS:
            raise InputError(f"controller {out.controller!r}: expected one of {CONTROLLERS}")
        if out.controller != "none" and not out.telescope:
            raise InputError(
                f"controller {out.controller!r} needs telescope = PRESET or FILE (its actuators)"
            )
        return out

    def audit_key(self):
        """The audit chain's HMAC key: the key file's bytes, made once when missing."""
        path = self.audit_key_file
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            # O_EXCL: two processes starting together do not make two keys.
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            except FileExistsError:
                pass
            else:
                with os.fdopen(fd, "w") as fh:
                    fh.write(secrets.token_hex(32) + "\n")
        key = path.read_bytes().strip()
        if len(key) < 32:
            raise InputError(
                f"audit key {path}: {len(key)} bytes, expected at least 32 (64 hex digits)"
            )
        return key


_HANDOFF_MM = {
    "travel_min_mm": "travel_min_m",
    "travel_max_mm": "travel_max_m",
    "max_step_mm": "max_step_m",
    "max_neighbour_difference_mm": "max_neighbour_difference_m",
    "verify_tolerance_mm": "verify_tolerance_m",
}


def _handoff(table, path):
    out = {}
    for key, value in table.items():
        # The travel's ends may be negative; every other limit is > 0.
        signed = key in ("travel_min_mm", "travel_max_mm")
        if (
            not isinstance(value, int | float)
            or isinstance(value, bool)
            or not math.isfinite(value)
            or (value <= 0 and not signed)
        ):
            want = "a finite number" if signed else "a number > 0"
            raise InputError(f"{path}: [handoff] {key} = {value!r}, expected {want}")
        if key in _HANDOFF_MM:
            out[_HANDOFF_MM[key]] = value * 1e-3
        elif key in ("expiry_s", "lock_timeout_s"):
            out[key] = float(value)
        elif key == "elevation_window_deg":
            out["elevation_window_rad"] = float(value) * 0.017453292519943295
        else:
            raise InputError(
                f"{path}: [handoff] {key} is not a setting; expected one of "
                f"{', '.join([*_HANDOFF_MM, 'expiry_s', 'elevation_window_deg', 'lock_timeout_s'])}"
            )
    h = HandoffSettings(**out)
    if h.travel_min_m >= h.travel_max_m:
        raise InputError(f"{path}: [handoff] travel_min_mm must be below travel_max_mm")
    return h


def load_settings(path):
    """Read a settings file.

    Parameters
    ----------
    path : str or Path
        The TOML file.

    Returns
    -------
    Settings

    Raises
    ------
    InputError
        A file that cannot be read, no ``root``, an unknown key, a value of the
        wrong kind, or a ``database_url`` of neither SQLite nor PostgreSQL (psycopg).
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read settings {path}: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"settings {path}: not valid TOML ({exc})") from None
    if "root" not in doc:
        raise InputError(f'settings {path}: no root; expected root = "FOLDER" (archive root)')
    here = path.parent

    def where(value):
        p = Path(value).expanduser()
        return p if p.is_absolute() else here / p

    handoff = _handoff(doc.pop("handoff", {}), path)
    known = {f.name for f in fields(Settings)} - {"handoff"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise InputError(
            f"settings {path}: {', '.join(unknown)} not a setting; expected {sorted(known)}"
        )
    cap = doc.get("raw_cap_bytes")
    if cap is not None and (not isinstance(cap, int) or isinstance(cap, bool) or cap <= 0):
        raise InputError(
            f"settings {path}: raw_cap_bytes = {cap!r}, expected an integer > 0 (bytes)"
        )
    for key in (
        "root",
        "inbox",
        "audit_key_file",
        "tokens_file",
        "audit_anchor_file",
        "controller_folder",
    ):
        if key in doc:
            doc[key] = where(doc[key])
    if "database_url" in doc:
        from dishsurf.service.archive import database_url

        try:
            database_url(doc["database_url"])
        except InputError as exc:
            raise InputError(f"settings {path}: {exc}") from None
    try:
        return Settings.for_root(doc.pop("root"), handoff=handoff, **doc)
    except InputError as exc:
        raise InputError(f"settings {path}: {exc}") from None
