"""The journal's one writer: an exclusive lock beside the file, with a record of who holds it."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from datetime import datetime, timezone
from pathlib import Path

import pytest

from loom import journal as journal_module
from loom._exceptions import JournalError, JournalLocked
from loom.journal import ChangeEntry, Holder, Journal, ValueChangeEntry, holder, lock_path

#: A process that opens the journal exclusive, announces an address, says so, and holds it until killed.
HOLDER = textwrap.dedent("""
    import sys
    from loom.journal import Journal

    journal = Journal(sys.argv[1], exclusive=True)
    journal.announce(sys.argv[2])
    print("held", flush=True)
    sys.stdin.read()
""")


def _commit(journal: Journal, value: float) -> int:
    return journal.commit(change_set=[ChangeEntry("a.x", value)], changes=[ValueChangeEntry("a.x", None, value)],
                          author="t").revision


@pytest.fixture
def held(tmp_path: Path):  # noqa: ANN201
    """A journal held by another process, which announced 127.0.0.1:50999; (path, process)."""
    path = tmp_path / "journal.sqlite3"
    with subprocess.Popen([sys.executable, "-c", HOLDER, str(path), "127.0.0.1:50999"], stdin=subprocess.PIPE,
                          stdout=subprocess.PIPE, text=True) as proc:
        try:
            assert proc.stdout.readline() == "held\n"  # the event: it holds the lock
            yield path, proc
        finally:
            proc.kill()


def test_an_exclusive_journal_records_its_holder_beside_the_file(tmp_path: Path):
    path = tmp_path / "journal.sqlite3"
    before = datetime.now(timezone.utc).replace(microsecond=0)
    with Journal(path, exclusive=True) as journal:
        journal.announce("127.0.0.1:50051")
        assert lock_path(path) == tmp_path / "journal.sqlite3.lock"
        record = Holder.from_json(lock_path(path).read_text())
        assert record == journal.holder
        assert (record.pid, record.host, record.address) == (os.getpid(), socket.gethostname(), "127.0.0.1:50051")
        assert before <= record.since <= datetime.now(timezone.utc)
        assert _commit(journal, 1.0) == 1
    assert holder(path) is None  # closed: released, and its record emptied
    assert lock_path(path).read_text() == ""
    with Journal(path, exclusive=True) as again:
        assert again.head() == 1


def test_a_second_writer_is_refused_with_one_line_naming_the_holder(held):
    path, proc = held
    found = holder(path)
    assert found is not None and (found.pid, found.address) == (proc.pid, "127.0.0.1:50999")
    assert found.host == socket.gethostname()
    with pytest.raises(JournalLocked) as caught:
        Journal(path, exclusive=True)
    since = f"{found.since:%Y-%m-%d %H:%M:%S} UTC"
    assert caught.value.message == (
        f"journal: {path} is held for writing by another solver: pid {proc.pid} on host {socket.gethostname()} "
        f"since {since}, serving 127.0.0.1:50999 (lock {path}.lock); stop that one first (`loom down` where it "
        f"was started)")
    assert isinstance(caught.value, JournalError) and caught.value.reason == "JOURNAL_LOCKED"
    assert caught.value.metadata["pid"] == str(proc.pid) and caught.value.metadata["address"] == "127.0.0.1:50999"


def test_readers_and_maintenance_open_a_held_journal_without_the_lock(held):
    path, _ = held
    with Journal(path) as reader:
        assert reader.head() == 0 and reader.holder is None
        with pytest.raises(JournalError, match=r"^journal: .* was not opened exclusive"):
            reader.announce("127.0.0.1:1")


def test_the_lock_dies_with_its_holder(held):
    path, proc = held
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)  # the event: it is gone; the kernel dropped its lock
    assert holder(path) is None
    with Journal(path, exclusive=True) as journal:
        assert journal.holder.pid == os.getpid()


def test_a_probe_does_not_make_a_writer_fail(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """`loom up` asks who holds the journal by taking the lock shared for an instant; a solver opening meanwhile
    retries instead of reporting a holder that is not there."""
    path = tmp_path / "journal.sqlite3"
    Journal(path).close()
    import fcntl

    fd = os.open(lock_path(path), os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_SH)  # a probe, caught in the act
    monkeypatch.setattr(journal_module, "LOCK_WAIT", 5.0)
    opened: list[Journal] = []
    retries: list[float] = []
    real_sleep = time.sleep

    def sleep(seconds: float) -> None:  # the probe lets go at the writer's first retry
        if not retries:
            fcntl.flock(fd, fcntl.LOCK_UN)
        retries.append(seconds)
        real_sleep(seconds)

    monkeypatch.setattr(journal_module.time, "sleep", sleep)
    try:
        opened.append(Journal(path, exclusive=True))
        assert opened[0].holder.pid == os.getpid()
        assert len(retries) == 1  # it did find the lock taken, and waited once
    finally:
        for journal in opened:
            journal.close()
        os.close(fd)


def test_a_journal_that_cannot_be_opened_gives_the_lock_back(tmp_path: Path):
    path = tmp_path / "journal.sqlite3"
    path.write_bytes(b"not a database, not at all" * 100)
    with pytest.raises(JournalError, match=r"is not a journal"):
        Journal(path, exclusive=True)
    assert holder(path) is None
