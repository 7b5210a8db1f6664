"""Progress on stderr: the bar on a terminal from the start, lines on a pipe, the console script's loading note."""

import io
import os
import pty
import select
import subprocess
import sys
import time

import pytest

from dctctrl import progress
from dctctrl.progress import Progress, clock


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_pipe_gets_one_line_per_finished_step():
    out = io.StringIO()
    with Progress(3, "compare", "run", stream=out) as bar:
        bar.status("building simulators")
        bar.step("backlash constant_2MPa done")
        bar.step()  # a run that finishes no row: no line
        bar.step("no-backlash two_level done", n=1)
    lines = out.getvalue().splitlines()
    assert [line.rsplit(",", 1)[0] for line in lines] == [
        "compare: building simulators", "compare: backlash constant_2MPa done [1/3]",
        "compare: no-backlash two_level done [3/3]"]
    assert "\r" not in out.getvalue()


def test_a_silent_pipe_gets_a_still_running_line(monkeypatch):
    monkeypatch.setattr(progress, "REFRESH_S", 0.01)
    monkeypatch.setattr(progress, "HEARTBEAT_S", 0.0)
    out = io.StringIO()
    with Progress(5, "compare", "run", stream=out):
        for _ in range(500):
            if "still running" in out.getvalue():
                break
            time.sleep(0.01)
    assert "compare: still running, 0 of 5 done" in out.getvalue()


def test_a_terminal_gets_the_bar_at_once_and_no_lines():
    term = _Terminal()
    bar = Progress(4, "compare", "run", stream=term)
    assert "compare" in term.getvalue() and "0/4" in term.getvalue()  # drawn before any run finishes
    bar.step("backlash constant_2MPa done")
    bar.close()
    bar.close()
    assert "4" in term.getvalue() and "backlash constant_2MPa done [" not in term.getvalue()


def test_disabled_is_silent():
    out = _Terminal()
    with Progress(2, "compare", "run", enabled=False, stream=out) as bar:
        bar.status("x")
        bar.step("y")
    assert out.getvalue() == ""


@pytest.mark.parametrize("seconds, text", [(5.24, "5.2 s"), (185, "3 min 5 s"), (3725, "1 h 2 min")])
def test_clock(seconds, text):
    assert clock(seconds) == text


def _run_on_a_terminal(argv):
    """Run ``python -m dctctrl.launch ARGV`` with stderr on a pseudo-terminal; (exit code, what it showed)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "dctctrl.launch", *argv], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    shown = b""
    while True:
        ready, _, _ = select.select([master], [], [], 60)
        if not ready:
            break
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        shown += chunk
    os.close(master)
    return proc.wait(60), shown.decode(errors="replace")


def test_the_console_script_shows_a_note_on_a_terminal_and_clears_it():
    code, shown = _run_on_a_terminal(["compare", "--workers", "0"])
    assert code == 2
    assert shown.startswith("dctctrl compare: loading\r")
    assert "\r\x1b[K" + "error: " in shown  # the error starts on a clean line


def test_the_console_script_writes_only_the_error_line_on_a_pipe():
    r = subprocess.run([sys.executable, "-m", "dctctrl.launch", "compare", "--workers", "0"], capture_output=True,
                       text=True, stdin=subprocess.DEVNULL)
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.strip().splitlines()) == 1 and r.stderr.startswith("error: ")
