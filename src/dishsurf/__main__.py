"""``python -m dishsurf``: the command line."""

from dishsurf.cli.main import run

run()
