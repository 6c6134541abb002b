"""``python -m dishsurf``: the command line."""

from dishsurf.cli.main import run

if __name__ == "__main__":
    run()
