"""Review mends of the inbox loop's fault handling: a database bug is not an outage,
a drop that cannot be taken does not hold up the queue or retention, /health and
/metrics show the loop's state without its messages."""

import errno
import warnings

import sqlalchemy as sa

from dishsurf.service import ingest
from dishsurf.service.api import create_app
from dishsurf.service.ingest import fault_kind, service_alarms
from dishsurf.service.metrics import exposition
from dishsurf.service.settings import Settings
from dishsurf.service.tokens import Tokens


def _operational(text):
    return sa.exc.OperationalError("INSERT INTO epochs ...", {}, Exception(text))


def test_a_database_bug_is_not_waited_out_as_an_outage():
    assert fault_kind(_operational("server closed the connection unexpectedly")) == (
        "database-unreachable"
    )
    assert fault_kind(_operational("database is locked")) == "database-unreachable"
    # A migration not run, a bug: fails the epoch as any error does.
    assert fault_kind(_operational("no such table: camera_health")) is None
    assert fault_kind(_operational('near "SELEC": syntax error')) is None
    assert fault_kind(OSError(errno.ENOSPC, "No space left on device")) == "disk-full"


class _Inbox:
    def scan(self):
        raise OSError(errno.ENOSPC, "No space left on device", "/srv/inbox/e9/C1.tif")


class _Worker:
    def __init__(self):
        self.queue, self.retained = [1, 2], False

    def process_one(self):
        return self.queue.pop() if self.queue else None

    def retain(self):
        self.retained = True


def test_a_drop_that_cannot_be_taken_does_not_hold_up_the_queue_or_retention():
    worker = _Worker()
    import threading

    try:
        ingest._one_pass(_Inbox(), worker, threading.Event())
    except OSError as exc:
        assert exc.errno == errno.ENOSPC  # the fault still raised, for the alarm
    else:
        raise AssertionError("the fault was swallowed")
    assert worker.queue == [] and worker.retained


def test_health_and_metrics_show_the_loop_without_its_messages(archive):
    a, log = archive
    alarms = service_alarms(a)
    alarms.raise_alarm("disk-full", "OSError: [Errno 28] No space left on device: '/srv/x'")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from fastapi.testclient import TestClient
        settings = Settings.for_root(a.root)
        app = create_app(settings, a, log, tokens=Tokens({}), loop_alive=lambda: False)
        doc = TestClient(app).get("/health").json()
        assert (doc["ok"], doc["status"]) == (False, "degraded")
        assert [x["kind"] for x in doc["alarms"]] == ["disk-full", "worker-stopped"]
        assert "/srv/x" not in str(doc) and all("message" not in x for x in doc["alarms"])
        text = exposition(a)
        assert 'dishsurf_service_alarms{kind="disk-full"} 1' in text
        assert 'dishsurf_service_alarms{kind="database-unreachable"} 0' in text
    finally:
        alarms.clear(a, log)
