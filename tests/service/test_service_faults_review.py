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
    def __init__(self, archive, log):
        self.archive, self.log, self.scans = archive, log, 0

    def scan(self, on_taken=None):
        self.scans += 1
        raise OSError(errno.ENOSPC, "No space left on device", "/srv/inbox/e9/C1.tif")


class _Worker:
    def __init__(self, archive, log):
        self.archive, self.log = archive, log
        self.queue, self.retained = [1, 2], False

    def recover(self):
        return 0

    def process_one(self, gate=None):
        return self.queue.pop() if self.queue else None

    def retain(self):
        self.retained = True


def test_a_drop_that_cannot_be_taken_does_not_hold_up_the_queue_or_retention(archive):
    import threading
    import time

    a, log = archive
    inbox, worker, stop = _Inbox(a, log), _Worker(a, log), threading.Event()
    loop = threading.Thread(
        target=ingest.run_loop,
        args=(inbox, worker, stop),
        kwargs={"poll_interval_s": 0.01, "max_backoff_s": 0.02},
    )
    loop.start()
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 5.0 and not (worker.retained and inbox.scans >= 3):
            time.sleep(0.01)
        # The fault still raised, for the alarm; the queue worked and retention run.
        assert worker.queue == [] and worker.retained and inbox.scans >= 3
        assert [x["kind"] for x in service_alarms(a).active()] == ["disk-full"]
        assert loop.is_alive()
    finally:
        stop.set()
        loop.join()
        service_alarms(a).clear(a, log)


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
