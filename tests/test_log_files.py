"""Where a log is written: a locked partial file renamed into place, so no log is ever a mix of two runs or a run in progress."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from logs.log_file import LogFile, LogWriteError, partial_path
from logs.reader import LogReader
from logs.recorder import Recorder
from logs.synthetic import random_ticks

pytestmark = pytest.mark.e2e

NXTWAY = [sys.executable, "-m", "nxtway.cli"]


def _write_log(path, ticks: int = 50, **metadata) -> None:
    with Recorder(path, {"nxtway.run": {"kind": "sil", **metadata}}) as rec:
        for t in random_ticks(ticks, 1):
            rec.record_tick(t, t.timing.tick * 4_000_000)


def test_a_log_is_written_beside_its_name_and_appears_there_only_when_finished(tmp_path):
    path = tmp_path / "run.mcap"
    rec = Recorder(path, {"nxtway.run": {"kind": "sil"}})
    for t in random_ticks(10, 1):
        rec.record_tick(t, t.timing.tick * 4_000_000)
    rec.flush()
    assert not path.exists() and partial_path(path).exists()
    rec.close()
    assert path.exists() and not partial_path(path).exists()
    with LogReader(path) as r:
        assert r.finished and [t.tick for t in r.ticks()] == list(range(10))


def test_a_second_writer_of_the_same_path_is_refused_and_the_first_log_is_whole(tmp_path):
    path = tmp_path / "same.mcap"
    first = Recorder(path, {"nxtway.run": {"kind": "sil", "who": "first"}})
    with pytest.raises(LogWriteError, match="another run is writing it now"):
        Recorder(path, {"nxtway.run": {"kind": "sil", "who": "second"}})
    for t in random_ticks(20, 1):
        first.record_tick(t, t.timing.tick * 4_000_000)
    first.close()
    with LogReader(path) as r:
        assert r.finished and r.problems == [] and r.metadata()["nxtway.run"]["who"] == "first"
        assert len(list(r.ticks())) == 20


def test_a_second_nxtway_sil_writing_the_same_path_is_refused_clearly(tmp_path):
    """Two processes, one destination: the second gets one line and exit 2, the first's log is its own, whole."""
    path = tmp_path / "shared.mcap"
    # an hour of simulated time takes minutes even at full speed: the first run is still writing whenever the second
    # (a whole interpreter start later, on a busy machine) reaches its open; it is interrupted below in any case
    first = subprocess.Popen([*NXTWAY, "sil", "--duration", "3600", "--out", str(path)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while not (partial_path(path).exists() and partial_path(path).stat().st_size > 0):  # the first holds the lock
            assert first.poll() is None, f"the first nxtway sil ended early: {first.stderr.read()}"
            assert time.monotonic() < deadline, "the first nxtway sil wrote no partial log within 60 s"
            subprocess.run(["sleep", "0.05"])
        second = subprocess.run([*NXTWAY, "sil", "--duration", "1", "--out", str(path)], capture_output=True, text=True, timeout=120)
        assert first.poll() is None  # still writing: the second met a run in progress
    finally:
        first.send_signal(signal.SIGINT)
        first.wait(timeout=120)
    assert second.returncode == 2, second.stderr
    assert "another run is writing it now" in second.stderr and "Traceback" not in second.stderr
    assert first.returncode == 130
    with LogReader(path) as r:
        assert r.finished and r.problems == []
        assert "interrupted" in r.metadata()["nxtway.aborted"]["reason"]
        assert "--duration 3600" in r.metadata()["nxtway.run"]["command_line"]


def test_the_partial_file_of_a_killed_run_is_taken_over_by_the_next(tmp_path):
    path = tmp_path / "again.mcap"
    script = textwrap.dedent(f"""
        import os
        from logs.recorder import Recorder
        rec = Recorder({str(path)!r}, {{"nxtway.run": {{"kind": "sil"}}}})
        rec.flush()
        os.kill(os.getpid(), 9)
    """)
    proc = subprocess.run([sys.executable, "-c", script])
    assert proc.returncode == -signal.SIGKILL and partial_path(path).exists() and not path.exists()
    _write_log(path, who="next")
    with LogReader(path) as r:
        assert r.finished and r.metadata()["nxtway.run"]["who"] == "next"
    assert not partial_path(path).exists()


def test_a_symlinked_destination_is_written_through_not_replaced(tmp_path):
    target = tmp_path / "real" / "log.mcap"
    target.parent.mkdir()
    target.write_bytes(b"old")
    link = tmp_path / "link.mcap"
    link.symlink_to(target)
    _write_log(link)
    assert link.is_symlink()
    with LogReader(target) as r:
        assert r.finished


def test_dev_null_and_a_fifo_are_written_straight(tmp_path):
    _write_log("/dev/null")
    fifo = tmp_path / "pipe.mcap"
    os.mkfifo(fifo)
    with pytest.raises(LogWriteError, match="FIFO and no process is reading it"):
        _write_log(fifo)
    reader = subprocess.Popen(["cat", str(fifo)], stdout=subprocess.PIPE)
    for _ in range(1500):  # until cat has the FIFO open (a probe that opened and closed it would give cat its EOF)
        try:
            _write_log(fifo, ticks=30)
            break
        except LogWriteError as exc:
            assert "no process is reading it" in str(exc)
            subprocess.run(["sleep", "0.02"])
    data = reader.communicate(timeout=60)[0]
    copy = tmp_path / "copy.mcap"
    copy.write_bytes(data)
    with LogReader(copy) as r:
        assert r.finished and len(list(r.ticks())) == 30


@pytest.mark.parametrize("make, expected", [
    (lambda d: (d / "file").write_text("x") and d / "file" / "x.mcap", "(?i)not a directory"),
    (lambda d: d, "it is a directory"),
])
def test_an_impossible_log_path_is_one_clear_error(tmp_path, make, expected):
    with pytest.raises(LogWriteError, match=expected):
        LogFile(make(tmp_path))


def test_nxtway_sil_with_an_out_under_a_file_says_so_without_a_traceback(tmp_path):
    (tmp_path / "FILE").write_text("x")
    proc = subprocess.run([*NXTWAY, "sil", "--duration", "1", "--out", "FILE/x.mcap"], capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "cannot write log" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("firmware", ["py", "c"])
def test_a_full_disk_ends_the_run_with_one_line_and_keeps_the_earlier_log(tmp_path, firmware):
    """RLIMIT_FSIZE makes writes past 200 kB fail (EFBIG) as a full disk would (ENOSPC): one error; what was written stays
    readable as NAME.partial.mcap, and the finished log already at NAME is untouched (issue 32, probe S1: it was replaced
    by the truncated one)."""
    path = tmp_path / "full.mcap"
    first = subprocess.run([*NXTWAY, "sil", "--duration", "1", "--out", str(path), "--firmware", firmware], capture_output=True,
                           text=True, timeout=300)
    assert first.returncode in (0, 1) and path.exists(), first.stderr
    before = path.read_bytes()

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    proc = subprocess.run([*NXTWAY, "sil", "--duration", "60", "--out", str(path), "--firmware", firmware], capture_output=True,
                          text=True, preexec_fn=limit, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert "cannot write log" in proc.stderr and f"what was written before is in {partial_path(path)}" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert path.read_bytes() == before  # the earlier, finished log
    with LogReader(partial_path(path)) as r:
        ticks = [t.tick for t in r.ticks()]
        assert not r.finished
        assert ticks and ticks == list(range(len(ticks)))


def test_a_log_name_ending_partial_is_refused(tmp_path):
    """Issue 32, probe S2: `--out x.partial.mcap` is where the run writing x.mcap keeps its log: refused, one line."""
    proc = subprocess.run([*NXTWAY, "sil", "--duration", "0.2", "--out", str(tmp_path / "x.partial.mcap")], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 2 and "a name ending .partial.mcap is where a run writes its log" in proc.stderr, proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_signals_from_another_thread_never_corrupt_a_log(tmp_path):
    """SIGINT sent while a thread of the process runs (as numpy's do) lands between writes, never inside one: 60 logs, all sound.

    With the old per-thread signal mask the kernel handed the signal to the
    unmasked thread and KeyboardInterrupt fired inside the protected write.
    """
    script = textwrap.dedent(f"""
        import os, random, signal, threading, time
        from logs.recorder import Recorder
        from logs.synthetic import random_ticks
        rng = random.Random(7)
        ticks = list(random_ticks(400, 3))
        for i in range(60):
            delay = rng.uniform(0.0, 0.02)
            try:
                threading.Thread(target=lambda d=delay: (time.sleep(d), os.kill(os.getpid(), signal.SIGINT))).start()
                with Recorder({str(tmp_path)!r} + f"/{{i}}.mcap", {{"nxtway.run": {{"kind": "sil"}}}}, chunk_size=256) as rec:
                    while True:
                        for t in ticks:
                            rec.record_tick(t, t.timing.tick * 4000000)
            except KeyboardInterrupt:
                pass
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    from mcap.reader import make_reader
    assert not list(tmp_path.glob("*.partial.mcap"))
    logs = sorted(tmp_path.glob("*.mcap"))
    assert len(logs) >= 40  # the others were interrupted before their Recorder was made
    for path in logs:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            count = sum(1 for _ in reader.iter_messages())
            assert count == reader.get_summary().statistics.message_count
        with LogReader(path) as r:
            assert r.finished and r.problems == [] and "interrupted" in r.metadata()["nxtway.aborted"]["reason"]
            counts = r.message_counts()
            assert counts["/firmware/input"] == counts["/firmware/output"]


def test_an_interrupted_replay_marks_its_log_aborted_and_its_counts_agree(tmp_path):
    """SIGINT in the middle of `nxtway replay --out`: exit 130, the replayed log finished, aborted, as many inputs as outputs."""
    recorded = tmp_path / "long.mcap"
    subprocess.run([*NXTWAY, "sil", "--duration", "120", "--out", str(recorded)], stdout=subprocess.DEVNULL, timeout=600)
    out = tmp_path / "replayed.mcap"
    proc = subprocess.Popen([*NXTWAY, "replay", str(recorded), "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(1200):
            if partial_path(out).exists() and partial_path(out).stat().st_size > 300_000:
                break
            assert proc.poll() is None, proc.stderr.read()
            subprocess.run(["sleep", "0.05"])
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "interrupted" in err and "Traceback" not in err
    with LogReader(out) as r:
        assert r.finished and r.problems == []
        assert "interrupted" in r.metadata()["nxtway.aborted"]["reason"]
        counts = r.message_counts()
        ticks = [t.tick for t in r.ticks()]
    assert counts["/firmware/input"] == counts["/firmware/output"] == len(ticks) and ticks == list(range(len(ticks)))
    with LogReader(recorded) as r:
        assert len(ticks) < r.message_counts()["/firmware/input"]


def test_a_junit_report_that_cannot_be_written_whole_leaves_no_file(tmp_path):
    """A full disk while the report is written (RLIMIT_FSIZE: writes past 100 bytes fail): one line, exit 2, and no empty or
    half report under its name (issue 32, probe m7). The log goes to /dev/null, which the limit does not reach."""
    report = tmp_path / "r.xml"

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (100, 100))

    proc = subprocess.run([*NXTWAY, "sil", "--duration", "0.2", "--out", "/dev/null", "--junit", str(report)], capture_output=True,
                          text=True, preexec_fn=limit, timeout=300)
    assert proc.returncode == 2 and f"--junit {report}: cannot write the report" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and list(tmp_path.iterdir()) == []
