"""schemathesis against the OpenAPI schema, engineer token, throwaway SQLite archive.

Few cases per route here (the suite's time budget); scripts/study_api_schema.py runs
100 per route and docs/service.md gives its figures.
"""

from service.schema_fuzz import fuzz, share_2xx


def test_every_route_answers_as_its_schema_says_and_never_5xx(tmp_path):
    stats = fuzz(tmp_path, max_examples=8, seed=1)
    assert len(stats) == 23
    failures = {route: s["failures"] for route, s in stats.items() if s["failures"]}
    assert failures == {}
    assert all(code < 500 for s in stats.values() for code in s["codes"])
    # Cases that name what exists reach the hand-off and get past it.
    for route in ("GET /epochs/{cid}", "POST /stroke-sets", "POST /stroke-sets/{sha}/apply"):
        assert share_2xx(stats[route]) > 0, (route, stats[route])
