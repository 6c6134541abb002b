"""The set-up the HTTP API's tests share: four actuators in a row, one epoch, tokens.

Used by tests/service/test_service_api.py (a simulated controller) and
tests/service/schema_fuzz.py (a document outbox): the same hand-off limits, the same
fake epoch taken into the archive, the same stroke set, so that both speak of the
same things.
"""

import math

import numpy as np

from dishsurf.service.handoff import CheckLimits, Handoff, StrokeSet
from dishsurf.service.ingest import Inbox
from dishsurf.service.tokens import Tokens, new_token
from service.service_support import drop, fake_epoch

__all__ = ["IDS", "LIMITS", "handoff_to", "ingest_one_epoch", "stroke_set", "tokens_for"]

IDS = [f"A{i}" for i in range(4)]
LIMITS = CheckLimits(-15e-3, 15e-3, 2e-3, 3e-3)


def handoff_to(archive, log, controller):
    """The hand-off of :data:`IDS` (neighbours along the row) to ``controller``."""
    return Handoff(archive, log, controller, limits=LIMITS, neighbours=[[0, 1], [1, 2], [2, 3]])


def ingest_one_epoch(archive, log, folder, inbox):
    """A fake epoch written under ``folder``, dropped into ``inbox`` and taken."""
    drop(fake_epoch(folder / "e", "2026-01-01T00:00:00Z"), inbox)
    Inbox(archive, log, inbox).scan()


def stroke_set(**options):
    """A set of four strokes, 0.1 to 0.4 mm from zero at 40 deg (``options``: of ``make``)."""
    return StrokeSet.make(
        epoch_id="e" * 64,
        elevation_rad=math.radians(40.0),
        from_positions_m=np.zeros(4),
        strokes_m=[1e-4, 2e-4, 3e-4, 4e-4],
        ids=IDS,
        limits=LIMITS,
        predicted_residual_m=30e-6,
        **options,
    )


def tokens_for(*roles):
    """A token per role: the :class:`Tokens` table and role -> request headers."""
    made = {role: new_token() for role in roles}
    tokens = Tokens({tid: (role, digest) for role, (tid, _, digest) in made.items()})
    auth = {role: {"Authorization": f"Bearer {tok}"} for role, (_, tok, _) in made.items()}
    return tokens, auth
