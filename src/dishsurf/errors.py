"""Exceptions and warnings raised by dishsurf.

Every error a user can cause is an :class:`InputError` (bad file, bad value, bad
option); every estimate that cannot be trusted is a :class:`FitError`. Both carry a
one-line message that names the problem and what was expected, which the command
line prints as it is, without a traceback.

A command that did its work and wrote its outputs, but whose result deserves a look
before it is used (a misfit beyond chance, nothing measured), ends by raising
:class:`Look`: the outputs stay, and the command line exits 4 ("done, but look").

The command line's exit codes:

====  ==========================================================================
code  meaning
====  ==========================================================================
0     done
2     bad input: an :class:`InputError` or a usage error (unknown option, ...)
3     failed: a :class:`FitError`, an estimate that failed or cannot be trusted
4     done, but look: the outputs are written, the :class:`Look` says why to look
70    internal error: a bug; one line and a report file with the traceback
130   interrupted (Ctrl-C)
141   the reader of the output went away (``dishsurf ... | head``)
====  ==========================================================================
"""

__all__ = ["DishsurfError", "DishsurfWarning", "FitError", "InputError", "Look"]


class DishsurfError(Exception):
    """Base class of every error dishsurf raises on purpose."""


class InputError(DishsurfError, ValueError):
    """Input that cannot be used as given: a file, a value, an option."""


class FitError(DishsurfError, RuntimeError):
    """An estimate that failed or cannot be trusted (no convergence, rank loss)."""


class DishsurfWarning(UserWarning):
    """Something was done on the user's behalf that they should know about."""


class Look(Exception):
    """Done, but look: raised by a command after it has written every output.

    Not a :class:`DishsurfError`: nothing failed, and ``except DishsurfError`` must
    not swallow it. The command line prints ``look: <reason>; ...`` on one line and
    exits 4.

    Parameters
    ----------
    *reasons : str
        One line each: what deserves a look and why.

    Examples
    --------
    >>> str(Look("nothing measured: every camera failed"))
    'nothing measured: every camera failed'
    """

    def __init__(self, *reasons):
        if not reasons:
            raise TypeError("Look needs at least one reason")
        self.reasons = tuple(str(r) for r in reasons)
        super().__init__("; ".join(self.reasons))
