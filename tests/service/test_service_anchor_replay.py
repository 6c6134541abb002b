"""An older anchor file put back (a replay) is detected by the anchor journal; what it
cannot detect (both put back) is pinned too."""

import json
import shutil

import pytest
import sqlalchemy as sa

from dishsurf.service.archive import audit
from dishsurf.service.audit import ANCHOR_FORMAT, AuditLog
from service.service_support import BACKENDS, KEY


def _append(a, log, n):
    for i in range(n):
        with a.engine.begin() as conn:
            log.append(conn, actor="test", action="note", subject="-", detail={"i": i})
        log.anchor()


def _cut(a, after):
    with a.engine.begin() as conn:
        conn.execute(sa.delete(audit).where(audit.c.seq > after))


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_older_anchor_put_back_after_a_cut_off_is_detected(archive, tmp_path):
    a, _ = archive
    path = tmp_path / "elsewhere/audit.anchor"
    log = AuditLog(a.engine, KEY, anchor_file=path)
    _append(a, log, 3)
    shutil.copy(path, tmp_path / "old.anchor")  # a valid anchor of entry 3 (HMAC holds)
    _append(a, log, 4)
    check = log.verify()
    assert check.ok and check.anchored_seq == 7 and check.anchor_no == 7
    # Entries 4-7 cut off and the anchor of entry 3 put back: the chain and that
    # anchor agree; only the journal knows of anchor 7.
    _cut(a, 3)
    shutil.copy(tmp_path / "old.anchor", path)
    (tmp_path / "emptied.journal").touch()  # the journal's evidence gone, not the file
    assert (
        AuditLog(a.engine, KEY, anchor_file=path, journal_file=tmp_path / "emptied.journal")
        .verify()
        .ok
    )
    check = log.verify()
    assert not check.ok and check.anchor_no == 3 and check.anchored_seq == 3
    assert check.n_entries == 3  # the chain itself checked, and sound
    assert "journal records anchor 7 (entry 7)" in check.reason and "replayed" in check.reason
    # Anchoring does not move past the evidence, entries appended or not.
    _append(a, log, 2)
    assert log.anchor() == 3 and not log.verify().ok
    assert json.loads(path.read_text())["anchor_no"] == 3


def test_a_replay_alone_and_a_deleted_anchor_file_are_reported(archive, tmp_path):
    a, _ = archive
    path = tmp_path / "audit.anchor"
    log = AuditLog(a.engine, KEY, anchor_file=path)
    _append(a, log, 2)
    old = path.read_bytes()
    _append(a, log, 1)
    path.write_bytes(old)  # the chain is whole, the anchor file is not the newest
    assert "replayed" in log.verify().reason
    path.unlink()
    check = log.verify()
    assert not check.ok and "no anchor file" in check.reason


def test_a_deleted_journal_is_reported_and_anchoring_holds(archive, tmp_path):
    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "audit.anchor")
    assert log.journal_file.exists() is False
    _append(a, log, 2)
    log.journal_file.unlink()
    check = log.verify()
    assert not check.ok and check.n_entries == 2 and check.anchor_no == 2
    assert f"the journal {log.journal_file} is missing (deleted?)" in check.reason
    _append(a, log, 1)  # the evidence stays: no new journal, no anchor moved
    assert not log.journal_file.exists() and log.read_anchor() == (2, log.entries()[1]["mac"])
    assert not log.verify().ok


def test_a_kill_before_the_first_journal_line_is_no_deleted_journal(archive, tmp_path, monkeypatch):
    from dishsurf.service import audit as audit_module

    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "audit.anchor")
    whole = audit_module._append_line

    def killed(path, data):  # the journal made; killed before its first line
        if data:
            raise KeyboardInterrupt("killed")
        whole(path, data)

    monkeypatch.setattr(audit_module, "_append_line", killed)
    with pytest.raises(KeyboardInterrupt):
        _append(a, log, 1)
    monkeypatch.setattr(audit_module, "_append_line", whole)
    check = log.verify()
    assert check.ok and check.anchor_no == 1 and log.journal_file.read_bytes() == b""
    _append(a, log, 1)
    assert log.verify().ok and log.newest_journaled().anchor_no == 2


def test_a_journal_line_altered_is_reported(archive, tmp_path):
    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "audit.anchor")
    _append(a, log, 2)
    lines = log.journal_file.read_text().splitlines()
    doc = json.loads(lines[-1])
    lines[-1] = json.dumps({**doc, "anchor_no": 99})  # hide the file's number
    log.journal_file.write_text("\n".join(lines) + "\n")
    check = log.verify()
    assert not check.ok and "journal" in check.reason and "HMAC does not hold" in check.reason


def test_an_unreadable_journal_keeps_the_chains_own_findings(archive, tmp_path):
    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "audit.anchor")
    _append(a, log, 4)
    log.journal_file.write_bytes(log.journal_file.read_bytes() + b"not json\n")
    with a.engine.begin() as conn:  # and entry 2 altered
        conn.execute(sa.update(audit).where(audit.c.seq == 2).values(actor="someone"))
    check = log.verify()
    assert not check.ok and check.n_entries == 2 and check.first_bad_seq == 2
    assert check.anchored_seq == 4 and check.anchor_no == 4
    assert "journal" in check.reason and "unreadable" in check.reason
    assert "MAC does not match the entry" in check.reason


def test_a_kill_between_the_anchor_file_and_its_journal_line_is_no_replay(archive, tmp_path):
    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "audit.anchor")
    _append(a, log, 3)
    # The last journal line torn half-way (or never written): the file is one ahead.
    text = log.journal_file.read_bytes()
    last = text.rstrip(b"\n").rsplit(b"\n", 1)[-1]
    log.journal_file.write_bytes(text[: len(text) - len(last) - 1] + last[:40])
    check = log.verify()
    assert check.ok and check.anchor_no == 3 and check.anchored_seq == 3
    _append(a, log, 1)  # and anchoring goes on, the journal's next line whole
    assert log.verify().ok and log.newest_journaled().anchor_no == 4


def test_two_torn_journal_appends_in_a_row_are_no_alarm_and_anchoring_goes_on(
    archive, tmp_path, monkeypatch
):
    from dishsurf.service import audit as audit_module

    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "audit.anchor")
    _append(a, log, 2)
    whole = audit_module._append_line
    # Two kills in a row, each while appending a journal line: 40 bytes of each written.
    monkeypatch.setattr(audit_module, "_append_line", lambda path, data: whole(path, data[:40]))
    _append(a, log, 2)
    monkeypatch.setattr(audit_module, "_append_line", whole)
    check = log.verify()
    assert check.ok, check.reason
    assert check.anchor_no == 4 and check.anchored_seq == 4
    assert log.newest_journaled().anchor_no == 2  # the torn lines left out
    _append(a, log, 1)
    check = log.verify()
    assert check.ok and check.anchor_no == 5 and check.anchored_seq == 5
    # The torn tail was cut before the line written: every line reads.
    lines = log.journal_file.read_bytes().split(b"\n")
    assert lines[-1] == b"" and [json.loads(x)["anchor_no"] for x in lines[:-1]] == [1, 2, 5]


def test_an_append_only_journal_ends_a_torn_tail_instead(archive, tmp_path, monkeypatch):
    from dishsurf.service import audit as audit_module

    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "audit.anchor")
    _append(a, log, 1)
    log.journal_file.write_bytes(log.journal_file.read_bytes() + b'{"format":"dish')

    def refused(fd, length):
        raise PermissionError(1, "Operation not permitted")  # chattr +a

    monkeypatch.setattr(audit_module.os, "ftruncate", refused)
    _append(a, log, 1)
    assert log.verify().ok and log.newest_journaled().anchor_no == 2
    assert log.journal_file.read_bytes().split(b"\n")[1] == b'{"format":"dish'


def test_an_anchor_of_the_first_format_is_read_and_moved_on(archive, tmp_path):
    import hashlib
    import hmac

    a, _ = archive
    path = tmp_path / "audit.anchor"
    plain = AuditLog(a.engine, KEY)
    _append(a, plain, 2)
    mac = plain.entries()[-1]["mac"]
    tag = hmac.new(KEY, f"dishsurf-audit-anchor/1\n2\n{mac}".encode(), hashlib.sha256)
    doc = {"format": "dishsurf-audit-anchor/1", "seq": 2, "mac": mac, "hmac": tag.hexdigest()}
    path.write_text(json.dumps(doc))
    log = AuditLog(a.engine, KEY, anchor_file=path)
    check = log.verify()
    assert check.ok and check.anchored_seq == 2 and check.anchor_no == 0
    _append(a, log, 1)
    doc = json.loads(path.read_text())
    assert doc["format"] == ANCHOR_FORMAT and doc["anchor_no"] == 1 and doc["length"] == 3
    assert log.verify().ok


def test_both_put_back_together_is_not_detected(archive, tmp_path):
    # The limit the docs state: the journal is a second witness only where whoever
    # replaces the anchor file cannot also rewrite the journal.
    a, _ = archive
    path = tmp_path / "audit.anchor"
    log = AuditLog(a.engine, KEY, anchor_file=path)
    _append(a, log, 3)
    saved = path.read_bytes(), log.journal_file.read_bytes()
    _append(a, log, 3)
    _cut(a, 3)
    path.write_bytes(saved[0])
    log.journal_file.write_bytes(saved[1])
    assert log.verify().ok


def test_a_restore_reanchors_past_the_journal(archive, tmp_path):
    a, _ = archive
    log = AuditLog(a.engine, KEY, anchor_file=tmp_path / "audit.anchor")
    _append(a, log, 5)
    _cut(a, 2)  # as a restored chain shorter than the one anchored
    assert not log.verify().ok
    assert log.reanchor() == 2
    check = log.verify()
    assert check.ok and check.anchor_no == 6 and check.anchored_seq == 2
