"""Detection of the sensed events that start the segments of an event-scheduled command.

A transmission controller runs on a fixed sample period. At each sample it reads
its sensors (:data:`dctctrl.profiles.SENSED_SIGNALS`: the shift-fork position, the
slip between the two speed sensors, the line pressure); once the signal of the next
pending segment is at or beyond its threshold, that segment starts ``delay_samples``
periods later (the time to act on a sample). A :class:`Detector` is that controller
for one run of an :class:`~dctctrl.profiles.EventScheduled` command; the simulator
stops its integration at every sample instant while a segment is pending, reads the
signal from the stage's outputs, and hands it to :meth:`Detector.observe`.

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
        """Physical times after ``t`` where the integration must stop: the command's knots, the next sample."""
        out = {s + self.command_delay for s in self.profile.breakpoints_at(self.starts)}
        if self.pending is not None:
            out.add(self.next_sample(t))
        return tuple(sorted(b for b in out if b > t + 1e-15))

    def observe(self, t: float, value: float) -> bool:
        """The controller's sample at ``t`` [s] read ``value`` of :attr:`signal`; True when a segment starts."""
        k = self.pending
        if k is None:
            return False
        seg = self.profile.segments[k]
        lo, hi = self.extremes.get(k, (value, value))
        self.extremes[k] = (min(lo, value), max(hi, value))
        hit = value >= seg.threshold if seg.direction == "above" else value <= seg.threshold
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
