"""Exceptions and warnings raised by dishsurf.

Every error a user can cause is an :class:`InputError` (bad file, bad value, bad
option); every estimate that cannot be trusted is a :class:`FitError`. Both carry a
one-line message that names the problem and what was expected, which the command
line prints as it is, without a traceback.
"""

__all__ = ["DishsurfError", "DishsurfWarning", "FitError", "InputError"]


class DishsurfError(Exception):
    """Base class of every error dishsurf raises on purpose."""


class InputError(DishsurfError, ValueError):
    """Input that cannot be used as given: a file, a value, an option."""


class FitError(DishsurfError, RuntimeError):
    """An estimate that failed or cannot be trusted (no convergence, rank loss)."""


class DishsurfWarning(UserWarning):
    """Something was done on the user's behalf that they should know about."""
