"""The progress bar of long work (canmon.cli._progress): drawn on a terminal, nothing anywhere else; the real
commands under a real pseudo-terminal, and through pipes."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from canmon.cli import main
from canmon.cli._progress import INTERVAL_S, Progress

ROOT = Path(__file__).resolve().parent.parent
BAR = "━"  # what rich draws a bar with


def test_a_stream_that_is_not_a_terminal_gets_nothing() -> None:
    stream = io.StringIO()
    with Progress("replaying x.log", 100.0, stream=stream) as bar:
        assert not bar.shown and not bar.due()
        bar.update(50.0, "t=12 s")
    assert stream.getvalue() == ""


def test_a_terminal_gets_the_bar_its_share_and_note_at_most_four_times_a_second() -> None:
    stream = io.StringIO()
    with Progress("replaying x.log", 200.0, stream=stream, force_terminal=True) as bar:
        assert bar.shown and not bar.due()  # not at once: a quarter second after it began
        time.sleep(INTERVAL_S + 0.05)
        assert bar.due()
        bar.update(50.0, "t=12 s")
        assert not bar.due()  # the next not before another quarter second
    text = stream.getvalue()
    assert "replaying x.log" in text and BAR in text and "25%" in text and "t=12 s" in text, text
    bar.close()  # idempotent


def test_replay_and_emulate_into_pipes_print_no_bar(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "flight.log"
    assert main(["emulate", "--fast", "--duration", "20", "--log", str(log)]) == 0
    _, err = capsys.readouterr()
    assert BAR not in err and "%" not in err and len(err.splitlines()) == 2, err  # its first and last line
    assert main(["replay", str(log), "--output", str(tmp_path / "flags.log")]) == 0
    out, err = capsys.readouterr()
    assert BAR not in out + err and "replaying" not in out + err, err


def _on_a_terminal(argv: list[str]) -> tuple[int, str, str]:
    """``canmon ARGV`` with stderr on a pseudo-terminal, stdout a pipe: (exit status, what the terminal
    got, stdout)."""
    import pty

    master, slave = pty.openpty()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "COLUMNS": "120", "TERM": "xterm"}
    proc = subprocess.Popen([sys.executable, "-m", "canmon", *argv], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    got = b""
    while True:
        try:
            chunk = os.read(master, 1 << 16)
        except OSError:  # the last writer closed it (EIO on Linux)
            break
        if not chunk:
            break
        got += chunk
    os.close(master)
    out = proc.stdout.read().decode() if proc.stdout else ""
    return proc.wait(timeout=120), got.decode(errors="replace"), out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a pseudo-terminal as Linux has it")
def test_on_a_terminal_replay_and_emulate_fast_show_a_bar_and_stdout_stays_clean(tmp_path: Path) -> None:
    log = tmp_path / "flight.log"
    rc, term, _ = _on_a_terminal(["emulate", "--fast", "--duration", "120", "--log", str(log)])
    assert rc == 0, term
    assert "emulating" in term and BAR in term and "of 120 s simulated" in term, term
    rc, term, out = _on_a_terminal(["replay", str(log), "--output", str(tmp_path / "flags.log")])
    assert rc == 0, term
    assert "replaying flight.log" in term and BAR in term and "%" in term, term
    assert "sensor frames accepted: 36,000 of 36,000" in out and BAR not in out  # the summary, on stdout alone
    # and -q: no bar either
    rc, term, _ = _on_a_terminal(["emulate", "--fast", "--duration", "30", "-q", "--log", str(tmp_path / "q.log")])
    assert rc == 0 and BAR not in term, term
