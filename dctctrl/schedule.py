"""Detection of the sensed events that start the segments of an event-scheduled command.

A transmission controller runs on a fixed sample period. At each sample it reads
its sensors (:data:`dctctrl.profiles.SENSED_SIGNALS`: the shift-fork position, the
slip between the two speed sensors, the line pressure); once the signal of the next
pending segment is at or beyond its threshold, that segment starts ``delay_samples``
periods later (the time to act on a sample). A :class:`Detector` is that controller
for one run of an :class:`~dctctrl.profiles.EventScheduled` command: the simulator
stops its integration at a sample instant, reads the signal from the stage's outputs
there and hands it to :meth:`Detector.observe`.

Stopping at every sample would restart the integrator every period (CVODES starts
again at first order with a small step, which doubled the cost of the stages before
lock-up). So the detector screens: the simulator integrates a chunk as if no segment
were pending, and :meth:`Detector.screen` reads the pending signal on the chunk's
output grid (every ``dt_out``) and names the first sample instant at which the signal
may be at or beyond the threshold: its value interpolated between the grid samples
either side, widened by their difference and by the second differences there (a bound
on the interpolation error for a signal that does not oscillate within two grid
periods: the model's band ends at 5 kHz, the grid is 100 kHz). The simulator then
re-integrates the chunk to stop at that instant and reads the signal exactly. A sample
the screen passes over is one whose reading could not have started the segment, so
the detections are those of stopping at every sample (``screen=False``, the reference
the tests compare with).

Time: the command's own clock reads ``t - command_delay`` (``actuator.command_delay``,
the executed command's lag behind its schedule), so the controller samples at the
physical times ``command_delay + k * sample_period``, and the profile's values (the
segment starts) are on the controller's clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dctctrl.errors import InputError
from dctctrl.profiles import SENSED_SIGNALS, EventScheduled


@dataclass
class Detector:
    """The controller of one run: which segment is pending, when it samples, what it saw.

    Parameters
    ----------
    profile : EventScheduled
    command_delay : float
        ``actuator.command_delay`` [s]: the controller's clock is this far behind the physical time.
    screen : bool
        Stop only at the samples :meth:`screen` names (default), or at every sample.

    Attributes
    ----------
    starts : list of float or None
        Each segment's start on the controller's clock [s]; None until detected.
    log : list of dict
        One entry per started segment after the first: ``segment``, ``signal``,
        ``threshold``, ``t_detected_s`` (the physical time of the detecting sample),
        ``t_start_s`` (the physical start of the segment) and ``value`` (the sensed
        value at the detecting sample, in the signal's unit).
    """

    profile: EventScheduled
    command_delay: float = 0.0
    screen: bool = True
    #: the sample instant [s] the integration stops at for an exact reading (screened runs), or None
    stop: float | None = field(init=False, default=None)
    starts: list = field(init=False)
    log: list = field(init=False, default_factory=list)
    #: the lowest and highest value each segment's signal was sampled at, for the message of an event never seen
    extremes: dict = field(init=False, default_factory=dict)

    def __post_init__(self):
        self.starts = [0.0] + [None] * (len(self.profile.segments) - 1)

    @property
    def pending(self) -> int | None:
        """Index of the next segment waiting for its event, or None when all have started."""
        return next((k for k, s in enumerate(self.starts) if s is None), None)

    @property
    def signal(self) -> str | None:
        """The stage output the pending segment watches (``x_sleeve``, ``slip_sensed`` or ``p_L``)."""
        k = self.pending
        return None if k is None else SENSED_SIGNALS[self.profile.segments[k].start][0]

    def values(self) -> np.ndarray:
        """The profile's values with the segments started so far (:meth:`EventScheduled.realised_values`)."""
        return self.profile.realised_values(self.starts)

    def next_sample(self, t: float) -> float:
        """The first sample instant after ``t`` [s] (physical time)."""
        Ts = self.profile.sample_period
        k = np.floor((t - self.command_delay) / Ts + 1e-9) + 1
        return float(self.command_delay + max(k, 0) * Ts)

    def is_sample(self, t: float) -> bool:
        """Whether ``t`` [s] is a sample instant (to 1 ns)."""
        Ts = self.profile.sample_period
        k = round((t - self.command_delay) / Ts)
        return k >= 0 and abs(self.command_delay + k * Ts - t) < 1e-9

    def breaks(self, t: float) -> tuple:
        """Physical times after ``t`` where the integration must stop: the command's knots and the sample
        to read (the next one, or the one :meth:`screen` named)."""
        out = {s + self.command_delay for s in self.profile.breakpoints_at(self.starts)}
        if self.pending is not None and not self.screen:
            out.add(self.next_sample(t))
        elif self.pending is not None and self.stop is not None:
            out.add(self.stop)
        return tuple(sorted(b for b in out if b > t + 1e-15))

    def reads(self, t: float) -> bool:
        """Whether the controller reads its sensor at ``t`` [s], the end of a chunk."""
        if self.pending is None:
            return False
        return self.is_sample(t) if not self.screen else self.stop is not None and abs(t - self.stop) < 1e-9

    def screen_chunk(self, T: np.ndarray, S: np.ndarray) -> float | None:
        """The first sample instant in ``(T[0], T[-1]]`` whose reading may start the pending segment.

        Parameters
        ----------
        T : (n,) array
            The chunk's start and its output samples [s], increasing.
        S : (n,) array
            The pending segment's signal there (:attr:`signal`, in its SI unit).

        Returns
        -------
        float or None
            That instant [s] (physical time), or None when no sample of the chunk can
            reach the threshold. Sets :attr:`stop` to it.
        """
        self.stop = None
        k = self.pending
        if k is None or not self.screen or len(T) < 2 or T[-1] <= T[0]:
            return None
        seg, Ts = self.profile.segments[k], self.profile.sample_period
        first = self.next_sample(T[0])
        n = int(np.floor((T[-1] + 1e-9 - first) / Ts)) + 1
        if n <= 0:
            return None
        ts = first + Ts * np.arange(n)
        j = np.clip(np.searchsorted(T, ts, side="right") - 1, 0, len(T) - 2)
        d1 = np.diff(S)
        d2 = np.abs(np.diff(S, 2)) if len(S) > 2 else np.zeros(1)
        curv = np.maximum(d2[np.clip(j - 1, 0, len(d2) - 1)], d2[np.clip(j, 0, len(d2) - 1)])
        w = (ts - T[j]) / (T[j + 1] - T[j])
        v = S[j] + w * d1[j]
        margin = np.abs(d1[j]) + curv + 1e-9 * (abs(seg.threshold) + np.abs(v))
        lo, hi = self.extremes.get(k, (float(v.min()), float(v.max())))
        self.extremes[k] = (min(lo, float(v.min())), max(hi, float(v.max())))
        may = v + margin >= seg.threshold if seg.direction == "above" else v - margin <= seg.threshold
        if not may.any():
            return None
        self.stop = float(ts[np.argmax(may)])
        return self.stop

    def observe(self, t: float, value: float) -> bool:
        """The controller's sample at ``t`` [s] read ``value`` of :attr:`signal`; True when a segment starts."""
        k = self.pending
        if k is None:
            return False
        seg = self.profile.segments[k]
        lo, hi = self.extremes.get(k, (value, value))
        self.extremes[k] = (min(lo, value), max(hi, value))
        hit = value >= seg.threshold if seg.direction == "above" else value <= seg.threshold
        self.stop = None
        if not hit:
            return False
        Ts = self.profile.sample_period
        start = round((t - self.command_delay) / Ts) * Ts + self.profile.delay_samples * Ts
        self.starts[k] = start
        self.log.append({"segment": k, "signal": seg.start, "threshold": seg.threshold, "t_detected_s": t,
                         "t_start_s": start + self.command_delay, "value": float(value)})
        return True

    def check_complete(self) -> None:
        """Raise :class:`InputError` naming the first segment whose event never came."""
        k = self.pending
        if k is None:
            return
        seg = self.profile.segments[k]
        unit = SENSED_SIGNALS[seg.start][1]
        seen = self.extremes.get(k)
        span = "it was never sampled" if seen is None else f"it ranged {seen[0]:.6g} .. {seen[1]:.6g} {unit}"
        raise InputError(f"{self.profile.source}: profile.segments[{k}] never started: {seg.start} never came "
                         f"{seg.direction} {seg.threshold:g} {unit} in the run ({span})")
