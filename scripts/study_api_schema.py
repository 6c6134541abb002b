"""Study: schemathesis against the service's OpenAPI schema, 100 cases per route.

In process (the ASGI app), an engineer token, a throwaway SQLite archive holding an
epoch, a stroke set whose dry run passed and a pending stroke document
(tests/service/schema_fuzz.py). Prints one line per route: cases, share of 2xx, the
status codes, failures (none expected: no 5xx, every status code, content type,
header and body as the schema documents), and the total failures last.

Usage (from the repository root; about a minute on 2 cores)::

    PYTHONPATH=src .venv/bin/python scripts/study_api_schema.py --cases 100 --seed 0
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from service.schema_fuzz import fuzz, share_2xx


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=100, help="cases per route, count")
    p.add_argument("--seed", type=int, default=0, help="hypothesis's seed")
    args = p.parse_args()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as d:
        stats = fuzz(Path(d), max_examples=args.cases, seed=args.seed)
    for route, s in stats.items():
        print(
            f"{route:32} {s['cases']:4d} cases  2xx {share_2xx(s):4.0%}  {s['codes']}"
            f"  {s['failures'] or ''}"
        )
    n_fail = sum(sum(s["failures"].values()) for s in stats.values())
    print(f"failures: {n_fail}; {time.monotonic() - t0:.0f} s")
    return 1 if n_fail else 0


if __name__ == "__main__":
    sys.exit(main())
