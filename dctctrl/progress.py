"""Progress of long work on stderr: a live bar on a terminal, one line per finished step on a pipe.

A long command (``dctctrl compare``, ``dctctrl optimize``) reports through one
:class:`Progress`:

* **on a terminal**, a tqdm bar drawn at once and redrawn every
  :data:`REFRESH_S` seconds by a background thread, so that its elapsed time and
  status text (``building simulators``, which includes compiling the C stage
  functions the first time with ``--compiled``) move even while no run finishes;
* **on a pipe or file**, one plain line per finished step of work (``compare:
  [12/48] backlash constant_2MPa ok, 3 min 5 s``), and a ``still running`` line
  after :data:`HEARTBEAT_S` seconds without one, so that a log shows at least
  one line per minute of work.

Both go to stderr: stdout stays for the result (``--json`` prints one object there
and nothing else).
"""

from __future__ import annotations

import sys
import threading
import time

#: Redraw period of the terminal bar [s].
REFRESH_S = 1.0
#: Longest silence on a pipe before a ``still running`` line [s].
HEARTBEAT_S = 30.0


def clock(seconds: float) -> str:
    """``5.2 s``, ``3 min 5 s`` or ``1 h 2 min``: an elapsed time [s] for a log line."""
    s = int(round(seconds))
    if seconds < 60:
        return f"{seconds:.1f} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s"
    return f"{s // 3600} h {s % 3600 // 60} min"


class Progress:
    """Progress of ``total`` units of work on stderr (see the module docstring).

    Parameters
    ----------
    total : int
        Units of work (runs, bounds).
    desc : str
        What is running, the first word of every line (``compare``).
    unit : str
        Name of one unit (``run``).
    enabled : bool
        False: silent. True (default): the bar on a terminal, lines anywhere else.
    stream : file, optional
        Where to write (default ``sys.stderr``).

    Use it as a context manager, or call :meth:`close`; the thread stops with it.
    """

    def __init__(self, total: int, desc: str, unit: str, enabled: bool = True, stream=None):
        from tqdm import tqdm

        self.stream = sys.stderr if stream is None else stream
        self.desc, self.total, self.done = desc, int(total), 0
        self.t0 = self._last = time.perf_counter()
        on = bool(enabled)
        self.terminal = on and _isatty(self.stream)
        self.lines = on and not self.terminal
        self.bar = tqdm(total=self.total, unit=unit, desc=desc, file=self.stream, dynamic_ncols=True,
                        disable=not self.terminal)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        if self.terminal or self.lines:
            self._thread = threading.Thread(target=self._tick, name=f"{desc}-progress", daemon=True)
            self._thread.start()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def elapsed(self) -> float:
        """Seconds since the start [s]."""
        return time.perf_counter() - self.t0

    def status(self, text: str) -> None:
        """What is happening now: the bar's status text, or one line on a pipe."""
        with self._lock:
            self.bar.set_postfix_str(text, refresh=self.terminal)
            if self.lines:
                self._line(text)

    def step(self, text: str = "", n: int = 1) -> None:
        """``n`` units finished; a ``text`` saying which finished step it completes is a line on a pipe."""
        with self._lock:
            self.done += n
            self.bar.update(n)
            if self.lines and text:
                self._line(f"{text} [{self.done}/{self.total}]")

    def close(self) -> None:
        """Stop the refresh thread and close the bar (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        with self._lock:
            self.bar.close()

    def _line(self, text: str) -> None:
        print(f"{self.desc}: {text}, {clock(self.elapsed())}", file=self.stream, flush=True)
        self._last = time.perf_counter()

    def _tick(self) -> None:
        while not self._stop.wait(REFRESH_S):
            with self._lock:
                if self.terminal:
                    self.bar.refresh()
                elif time.perf_counter() - self._last >= HEARTBEAT_S:
                    self._line(f"still running, {self.done} of {self.total} done")


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False
