"""Targets for the FigureProcess tests, imported by name in the other process."""

import os


def write_pid(path):
    """Write the id of the process that runs this."""
    with open(path, "w") as f:
        f.write(str(os.getpid()))


def only_in(path, pid):
    """Write the process id, but fail in any process other than ``pid``."""
    if os.getpid() != pid:
        raise RuntimeError("not in the process asked for")
    write_pid(path)


def refuse(path):
    """Fail everywhere, as a figure with bad arguments does."""
    raise ValueError(f"cannot draw {path}")
