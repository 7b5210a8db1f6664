"""Low-dimensional command families that a robust design searches over.

Each family maps a parameter vector ``theta`` (SI units, one entry per :attr:`Family.names`)
to a line-pressure command of fixed shape, so that one simulator build runs every member
of the family. Both families share the phases of an engagement:

* ``p_fill`` [Pa]: from the command, to close the free-fly gap;
* ``p_cone`` [Pa]: the cone pressure that synchronises;
* ``p_release`` [Pa]: the pressure the synchroniser is released to before the speeds
  meet, so that the cone torque leaves the driveline gently, and that pushes the ring aside;
* ``p_dog`` [Pa]: the pressure the sleeve meets the dog teeth with, and holds.

Each change of level is a ramp at the regulator's rate limit ``actuator.p_rate_max``
(times the family's ``ramp`` fraction for the release), so every command of either family
is continuous and within the rate limit. In the time family the ramps never overlap; in the
event family each segment ramps from the command's value when its event comes
(:attr:`dctctrl.profiles.Segment.rate`), also when the ramp before it has not ended.

* :class:`EventFamily` starts each phase on an event a transmission controller senses
  (:class:`dctctrl.profiles.EventScheduled`): the fork position before cone contact, the
  sensed slip, the fork position past the blocker ring.
* :class:`TimeFamily` starts each phase at a fixed time from the command
  (:class:`dctctrl.profiles.PiecewiseLinear`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dctctrl import profiles
from dctctrl.errors import InputError
from dctctrl.params import PowertrainParams
from dctctrl.profiles import Profile

#: Controller sample period of the event-scheduled family [s] and its reaction in samples.
SAMPLE_PERIOD_S = 1e-3
DELAY_SAMPLES = 1
#: The shortest knot spacing of a ramp [s] (a level that does not change still gets a knot).
MIN_RAMP_S = 1e-4


@dataclass(frozen=True)
class Family:
    """A command family: named bounded parameters and the command of each parameter vector.

    Attributes
    ----------
    kind : str
        ``"event"`` or ``"time"``.
    names, units : tuple of str
    lower, upper : tuple of float
        Bounds of each parameter, in its unit (SI).
    rate_pa_s : float
        The regulator's rate limit [Pa/s] (``actuator.p_rate_max``).
    """

    kind: str
    names: tuple
    units: tuple
    lower: tuple
    upper: tuple
    rate_pa_s: float

    @property
    def dim(self) -> int:
        return len(self.names)

    def clip(self, theta) -> np.ndarray:
        return np.clip(np.asarray(theta, dtype=float), self.lower, self.upper)

    def to_unit(self, theta) -> np.ndarray:
        """``theta`` scaled to [0, 1] per parameter (the search's coordinates)."""
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return (np.asarray(theta, dtype=float) - lo) / (hi - lo)

    def from_unit(self, u) -> np.ndarray:
        lo, hi = np.asarray(self.lower), np.asarray(self.upper)
        return self.clip(lo + np.clip(np.asarray(u, dtype=float), 0.0, 1.0) * (hi - lo))

    def check(self, theta) -> np.ndarray:
        v = np.asarray(theta, dtype=float)
        if v.shape != (self.dim,) or not np.all(np.isfinite(v)):
            raise InputError(f"a {self.kind}-scheduled command takes {self.dim} finite parameters "
                             f"({', '.join(self.names)}), got {theta!r}")
        return v

    def as_dict(self, theta) -> dict:
        """``{name: value}`` of ``theta`` (SI units)."""
        return {n: float(v) for n, v in zip(self.names, self.check(theta))}

    def ramp_s(self, p_from: float, p_to: float, fraction: float = 1.0) -> float:
        """Duration [s] of a ramp from ``p_from`` to ``p_to`` [Pa] at ``fraction`` of the rate limit."""
        return max(abs(p_to - p_from) / (fraction * self.rate_pa_s), MIN_RAMP_S)

    def profile(self, theta, source: str = "<robust design>") -> Profile:  # pragma: no cover - abstract
        raise NotImplementedError

    def constant(self, p_pa: float) -> np.ndarray:
        """The parameters whose command is the constant ``p_pa`` [Pa]: every pressure at ``p_pa``, the release
        ramp at the full rate limit, the thresholds and times mid-range (they change nothing then)."""
        theta = 0.5 * (np.asarray(self.lower) + np.asarray(self.upper))
        for n in PRESSURE_NAMES:
            theta[self.names.index(n)] = p_pa
        theta[self.names.index("ramp")] = 1.0
        return self.clip(theta)


PRESSURE_NAMES = ("p_fill", "p_cone", "p_release", "p_dog")


def _pressure_bounds(p: PowertrainParams) -> tuple[float, float]:
    return 0.3e6, p.actuator.p_max


@dataclass(frozen=True)
class EventFamily(Family):
    """Phases started on sensed events; see the module docstring.

    Parameters: ``p_fill`` [Pa]; ``x_cone`` [m], the fork position at which the ramp to
    ``p_cone`` [Pa] starts; ``slip_release`` [rad/s], the sensed slip below which the ramp
    down to ``p_release`` [Pa] starts; ``ramp`` [-], the release ramp's fraction of the rate
    limit; ``x_dog`` [m], the fork position past the blocker ring at which the ramp to
    ``p_dog`` [Pa] starts.
    """

    @classmethod
    def of(cls, p: PowertrainParams) -> "EventFamily":
        s = p.synchronizer
        lo_p, hi_p = _pressure_bounds(p)
        ring_end = s.ring_gap + s.ring_chamfer_length
        return cls("event",
                   ("p_fill", "x_cone", "p_cone", "slip_release", "p_release", "ramp", "x_dog", "p_dog"),
                   ("Pa", "m", "Pa", "rad/s", "Pa", "-", "m", "Pa"),
                   (lo_p, 0.2 * s.ring_gap, lo_p, 1.0, lo_p, 0.2, ring_end + 1e-4, lo_p),
                   (hi_p, 0.999 * s.ring_gap, hi_p, 40.0, hi_p, 1.0, s.gear_gap - 1e-4, hi_p),
                   p.actuator.p_rate_max)

    def profile(self, theta, source: str = "<robust design>") -> Profile:
        d = self.as_dict(theta)
        f, c, r, g = d["p_fill"], d["p_cone"], d["p_release"], d["p_dog"]
        R = self.rate_pa_s
        segs = [{"start": "command", "times": [0.0, MIN_RAMP_S], "pressures": [f, f]},
                {"start": "fork_position", "above": d["x_cone"], "rate": R, "times": [0.0], "pressures": [c]},
                {"start": "slip", "below": d["slip_release"], "rate": d["ramp"] * R, "times": [0.0],
                 "pressures": [r]},
                {"start": "fork_position", "above": d["x_dog"], "rate": R, "times": [0.0], "pressures": [g]}]
        return profiles.from_dict({"kind": "event_scheduled", "sample_period": SAMPLE_PERIOD_S,
                                   "delay_samples": DELAY_SAMPLES, "segments": segs}, source=source)


@dataclass(frozen=True)
class TimeFamily(Family):
    """Phases started at fixed times from the command; see the module docstring.

    Parameters: ``p_fill`` [Pa] held for ``t_fill`` [s]; a ramp to ``p_cone`` [Pa] held
    until ``t_release`` [s] from the command; a ramp down to ``p_release`` [Pa] at
    ``ramp`` [-] of the rate limit, held until ``t_dog`` [s]; a ramp to ``p_dog`` [Pa], held.
    Each start is at least the end of the ramp before it.
    """

    @classmethod
    def of(cls, p: PowertrainParams, horizon_s: float) -> "TimeFamily":
        lo_p, hi_p = _pressure_bounds(p)
        return cls("time", ("p_fill", "t_fill", "p_cone", "t_release", "p_release", "ramp", "t_dog", "p_dog"),
                   ("Pa", "s", "Pa", "s", "Pa", "-", "s", "Pa"),
                   (lo_p, 0.0, lo_p, 0.0, lo_p, 0.2, 0.0, lo_p),
                   (hi_p, 0.3 * horizon_s, hi_p, horizon_s, hi_p, 1.0, 1.5 * horizon_s, hi_p),
                   p.actuator.p_rate_max)

    def profile(self, theta, source: str = "<robust design>") -> Profile:
        d = self.as_dict(theta)
        f, c, r, g = d["p_fill"], d["p_cone"], d["p_release"], d["p_dog"]
        t1 = max(d["t_fill"], MIN_RAMP_S)
        t2 = t1 + self.ramp_s(f, c)
        t3 = max(d["t_release"], t2 + MIN_RAMP_S)
        t4 = t3 + self.ramp_s(c, r, d["ramp"])
        t5 = max(d["t_dog"], t4 + MIN_RAMP_S)
        t6 = t5 + self.ramp_s(r, g)
        return profiles.piecewise_linear([0.0, t1, t2, t3, t4, t5, t6], [f, f, c, c, r, r, g], source=source)


def family(kind: str, p: PowertrainParams, horizon_s: float) -> Family:
    """The ``"event"`` or ``"time"`` family of model ``p``; ``horizon_s`` [s] scales the time family's starts."""
    if kind == "event":
        return EventFamily.of(p)
    if kind == "time":
        return TimeFamily.of(p, horizon_s)
    raise InputError(f"--schedule {kind!r} must be 'event' or 'time'")
