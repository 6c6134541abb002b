"""A simulated surface controller: travel limits, stuck actuators and lag.

The hand-off (:mod:`dishsurf.service.handoff`) talks to a controller through four
members: ``ids`` (the actuators, in order), ``command(positions_m, *, stroke_set)``,
``indicated_m()`` (the positions the controller's encoders report) and ``mode()``
(``remote``, or ``local`` / ``maintenance`` when someone at the telescope has it). This one moves
every actuator from where it was toward its commanded position as
``1 - exp(-t / lag_s)``, clips commands to its travel and leaves stuck actuators where
they are, so that a verification has something real to find.

Examples
--------
>>> c = SimulatedController(["A", "B"], travel_m=(-0.01, 0.01), stuck=["B"])
>>> c.command([0.002, 0.002])
>>> c.indicated_m().tolist()
[0.002, 0.0]
"""

from __future__ import annotations

import math
import time

import numpy as np

from dishsurf.errors import InputError

__all__ = ["SimulatedController"]


class SimulatedController:
    """Actuators that follow their commands, within limits, with a lag.

    Parameters
    ----------
    ids : sequence of str
        Actuator ids, in the order of every position array.
    travel_m : (float, float)
        Lowest and highest position, m; commands beyond are clipped.
    stuck : iterable of str
        Actuators that do not move.
    lag_s : float
        Time constant of the motion, s (0: at once).
    clock : callable
        Seconds (monotonic); tests pass their own.
    """

    def __init__(self, ids, *, travel_m=(-0.015, 0.015), stuck=(), lag_s=0.0, clock=time.monotonic):
        self.ids = tuple(ids)
        self.travel_m = (float(travel_m[0]), float(travel_m[1]))
        index = {a: i for i, a in enumerate(self.ids)}
        unknown = [a for a in stuck if a not in index]
        if unknown:
            raise InputError(f"stuck actuators {unknown[:3]} are not among the ids")
        self._stuck = np.zeros(len(self.ids), dtype=bool)
        self._stuck[[index[a] for a in stuck]] = True
        self.lag_s = float(lag_s)
        self._clock = clock
        self._start = np.zeros(len(self.ids))
        self._target = np.zeros(len(self.ids))
        self._t0 = clock()
        self.commands = 0
        #: ``remote``, ``local`` or ``maintenance`` (tests switch it).
        self.mode_now = "remote"

    def mode(self):
        """The controller's mode."""
        return self.mode_now

    def indicated_m(self):
        """The positions now, (A,) m."""
        if self.lag_s <= 0:
            frac = 1.0
        else:
            frac = 1.0 - math.exp(-(self._clock() - self._t0) / self.lag_s)
        return self._start + (self._target - self._start) * frac

    def command(self, positions_m, *, stroke_set=None):
        """Move every actuator toward ``positions_m``, (A,) m (clipped to the travel).

        ``stroke_set`` (the set commanded, None for a rollback to zero) is not needed here.
        """
        p = np.asarray(positions_m, dtype=float)
        if p.shape != (len(self.ids),) or not np.all(np.isfinite(p)):
            raise InputError(f"a command needs {len(self.ids)} finite positions, got {p.shape}")
        now = self.indicated_m()
        self._start = now
        self._target = np.where(self._stuck, now, np.clip(p, *self.travel_m))
        self._t0 = self._clock()
        self.commands += 1
