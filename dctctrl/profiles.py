"""Line-pressure profiles p_L(t): the control input of the synchronizer actuator.

A profile gives the line pressure ``p_L`` [Pa] that feeds the actuator chamber as a
function of the time ``t`` [s] since the pressure command (``t = 0``). There are five
kinds, all piecewise linear, all holding their last value for ever:

=============  ==========================================  ==============================
kind           fields                                      p_L(t)
=============  ==========================================  ==============================
``constant``   ``p``                                       ``p``
``step``       ``p_initial, p_final, t_step``              ``p_initial`` for t < t_step,
                                                           then ``p_final``
``ramp``       ``p_initial, p_final, t_start, t_end``      hold ``p_initial``, straight
                                                           line, hold ``p_final``
``two_level``  ``p_high, t_high, p_low``                   boost ``p_high`` for t < t_high,
                                                           then hold ``p_low``
``table``      ``times, pressures``                        linear between the points, hold
                                                           the last value
=============  ==========================================  ==============================

Two more kinds have a *fixed shape*: their segments are their knots, never merged,
so that :attr:`Profile.n_segments` (and the length of :meth:`Profile.values`)
depends only on the number of knots, not on their values. One simulator built for
such a profile runs every profile with as many knots (an optimiser's iterates, its
optimum):

======================  ======================  =====================================
kind                    fields                  p_L(t)
======================  ======================  =====================================
``piecewise_constant``  ``times, pressures``    ``pressures[i]`` on ``[times[i],
                                                times[i+1])``, hold the last level
``piecewise_linear``    ``times, pressures``    linear between the knots, hold the
                                                last value
======================  ======================  =====================================

In both, ``times`` are the knot times (segment starts for ``piecewise_constant``):
the first is 0 and they strictly increase; ``pressures`` has one value per time.
Equal neighbouring levels and collinear knots are kept as they are. A ``table``
with the same points gives the same pressures, but merges flat runs and collinear
points, so its shape depends on the values.

Conventions, the same in :meth:`Profile.value` (numpy) and :meth:`Profile.expr`
(CasADi), which agree bit for bit:

* a jump is right-continuous: at ``t = t_step`` the step profile already gives
  ``p_final``; at ``t = t_high`` the two-level profile already gives ``p_low``;
* at a breakpoint the value is exact (``value(t_end) == p_final``, ``value(times[i])
  == pressures[i]``); there is no smoothing;
* before the command (``t < 0``) a profile holds its value at ``t = 0``.

:meth:`Profile.breakpoints` lists the times > 0 of every jump or kink; the
simulator stops its integration there so that no step straddles one. For the
fixed-shape kinds it lists every knot after ``t = 0``, also where the jump or
kink happens to be zero.

A profile file (``controllers/*.toml``) holds one table ``[profile]`` with the
``kind`` and its fields in SI units (Pa, s). A pressure may also be a string with a
unit, read by :func:`parse_pressure` (``p_high = "8 MPa"``)::

    [profile]
    kind = "ramp"
    p_initial = 1.0e6     # Pa
    p_final = "6 MPa"
    t_start = 0.005       # s
    t_end = 0.040         # s

:meth:`Profile.to_toml` writes such a file; :func:`load_profile` reads it back to an
equal profile (every float is written with ``repr``, so bit for bit).

Every class of bad input raises :class:`~dctctrl.errors.InputError` with one line
naming the file and the field (``controllers/x.toml: profile.t_end = 0.01 s must be
greater than profile.t_start = 0.02 s``).
"""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass, field, fields, replace
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from dctctrl.errors import InputError
from dctctrl.params import read_toml, resolve_named
from dctctrl.resources import package_dir

#: Directory of the profiles shipped with the package (``controllers/`` in a checkout).
CONTROLLERS_DIR = package_dir("dctctrl.controllers")

#: Pressure units accepted by :func:`parse_pressure` (lower case) -> Pa.
PRESSURE_UNITS = {
    "": Decimal(1),
    "pa": Decimal(1),
    "kpa": Decimal(10) ** 3,
    "mpa": Decimal(10) ** 6,
    "bar": Decimal(10) ** 5,
    "psi": Decimal("6894.757293168361"),
}
_UNIT_NAMES = "Pa, kPa, MPa, bar or psi"
_PRESSURE_RE = re.compile(
    r"\s*([+-]?(?:infinity|inf|nan|(?:\d+(?:\.\d*)?|\.\d+)(?:e[+-]?\d+)?))[ \t]*([a-z]*)\s*",
    re.IGNORECASE,
)


# ----------------------------------------------------------------------------- parsing


def parse_pressure(text: str, option: str = "--pressure") -> float:
    """Read a pressure with an optional unit.

    Parameters
    ----------
    text : str
        A number with an optional, case-insensitive unit: ``"2MPa"``, ``"2 MPa"``,
        ``"20bar"``, ``"1500kPa"``, ``"2e6Pa"``, ``"300 psi"``. A bare number
        (``"2e6"``) is in Pa. A real number (not bool) is taken as Pa.
    option : str
        What the text came from (``--pressure``, ``file.toml: profile.p_high``); it
        starts the error message.

    Returns
    -------
    float
        The pressure [Pa], finite and >= 0 (0 Pa is valid).

    Raises
    ------
    InputError
        One line naming ``option`` and the bad text: malformed, unknown unit,
        negative or not finite.
    """
    if isinstance(text, numbers.Real) and not isinstance(text, bool):
        value = float(text)
        shown = repr(text)
    elif isinstance(text, str):
        m = _PRESSURE_RE.fullmatch(text)
        if m is None:
            raise InputError(
                f"{option}: cannot read pressure {text!r}; write a number with an optional unit "
                f"{_UNIT_NAMES}, e.g. '2MPa' (a bare number is Pa)"
            )
        number, unit = m.groups()
        if unit.lower() not in PRESSURE_UNITS:
            raise InputError(f"{option}: unknown pressure unit {unit!r} in {text!r}; use {_UNIT_NAMES}")
        try:
            value = float(Decimal(number) * PRESSURE_UNITS[unit.lower()])
        except InvalidOperation:  # pragma: no cover - the regex admits only valid numbers
            raise InputError(f"{option}: cannot read pressure {text!r}") from None
        shown = repr(text)
    else:
        raise InputError(
            f"{option}: a pressure must be a number in Pa or a string with a unit such as '2MPa', "
            f"got {type(text).__name__} {text!r}"
        )
    if not math.isfinite(value):
        raise InputError(f"{option}: pressure {shown} is not finite")
    if value < 0.0:
        raise InputError(f"{option}: pressure {shown} is negative; a line pressure is >= 0 Pa")
    return value + 0.0  # -0.0 -> 0.0


def _mpa(p: float) -> str:
    return f"{p / 1e6:.4g} MPa"


def _ms(t: float) -> str:
    return f"{t * 1e3:.4g} ms"


def _check_time(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{where} must be a number in s, got {type(value).__name__} {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{where} = {value} s is not finite")
    if value < 0.0:
        raise InputError(f"{where} = {value:g} s is negative; times count from the pressure command")
    return value + 0.0


def _check_pressure(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, str)):
        raise InputError(
            f"{where} must be a number in Pa or a string with a unit such as '2MPa', "
            f"got {type(value).__name__} {value!r}"
        )
    if isinstance(value, str):
        return parse_pressure(value, option=where)
    value = float(value)
    if not math.isfinite(value):
        raise InputError(f"{where} = {value} Pa is not finite")
    if value < 0.0:
        raise InputError(f"{where} = {value:g} Pa is negative; a line pressure is >= 0 Pa")
    return value + 0.0


def _check_list(value: Any, where: str, unit: str) -> list:
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, np.ndarray)):
        raise InputError(f"{where} must be a list of values [{unit}], got {type(value).__name__} {value!r}")
    value = list(value)
    if not value:
        raise InputError(f"{where} must be a non-empty list of values [{unit}]")
    return value


def _spec(unit: str, doc: str):
    """Field metadata: SI unit ("Pa", "s", "Pa[]", "s[]") and description."""
    return field(metadata=dict(unit=unit, doc=doc))


# ----------------------------------------------------------------------------- profiles


@dataclass(frozen=True)
class Profile:
    """Base class of the line-pressure profiles; build one with the factory functions.

    A profile is a right-continuous piecewise-linear function of time. Internally it
    is a list of segments ``(start, p, slope)``: on ``[start_k, start_{k+1})`` the
    pressure is ``p_k + slope_k * (t - start_k)``; the last segment is flat. The
    kinds with ``fixed_shape`` keep one segment per knot; the others drop
    zero-width segments and merge a segment into the previous one where the same
    line goes on.

    Attributes
    ----------
    kind : str
        ``"constant"``, ``"step"``, ``"ramp"``, ``"two_level"``, ``"table"``,
        ``"piecewise_constant"`` or ``"piecewise_linear"``.
    fixed_shape : bool
        Class attribute: the segments are the knots, whatever their values.
    source : str
        Where the profile came from (a file, or ``"<memory>"``); names it in error
        messages. It is not part of equality.
    """

    kind: ClassVar[str] = ""
    fixed_shape: ClassVar[bool] = False
    source: str = field(default="<memory>", kw_only=True, compare=False)

    # --- construction -----------------------------------------------------------------

    def __post_init__(self):
        for f in self._fields():
            where = f"{self.source}: profile.{f.name}"
            unit = f.metadata["unit"]
            value = getattr(self, f.name)
            if unit == "Pa":
                value = _check_pressure(value, where)
            elif unit == "s":
                value = _check_time(value, where)
            elif unit == "Pa[]":
                items = _check_list(value, where, "Pa")
                value = tuple(_check_pressure(v, f"{where}[{i}]") for i, v in enumerate(items))
            elif unit == "s[]":
                items = _check_list(value, where, "s")
                value = tuple(_check_time(v, f"{where}[{i}]") for i, v in enumerate(items))
            object.__setattr__(self, f.name, value)
        self._check()
        segs = self._raw_segments()
        if self.fixed_shape:  # one segment per knot: the shape does not depend on the values
            starts, ps, slopes = ([float(v) for v in col] for col in zip(*segs))
            breaks = tuple(starts[1:])
        else:
            starts, ps, slopes = _normalise(segs)
            breaks = tuple(starts[1:])
        object.__setattr__(self, "_starts", np.array(starts, dtype=float))
        object.__setattr__(self, "_p", np.array(ps, dtype=float))
        object.__setattr__(self, "_slopes", np.array(slopes, dtype=float))
        object.__setattr__(self, "_breaks", breaks)

    @classmethod
    def _fields(cls):
        return [f for f in fields(cls) if f.name != "source"]

    def _check(self) -> None:
        """Rules between fields; overridden by the kinds that have any."""

    def _raw_segments(self) -> list[tuple[float, float, float]]:  # pragma: no cover
        raise NotImplementedError

    def _levels(self) -> list[tuple[str, float, float]]:  # pragma: no cover
        """``(field, pressure, time it is reached)`` for every pressure level."""
        raise NotImplementedError

    # --- evaluation -----------------------------------------------------------------

    def value(self, t):
        """The line pressure [Pa] at time(s) ``t`` [s], with numpy.

        Parameters
        ----------
        t : float or array_like
            Finite time(s) since the pressure command [s].

        Returns
        -------
        float or numpy.ndarray
            A float for a scalar ``t``, else an array of the shape of ``t``. Equal, bit
            for bit, to :meth:`expr` evaluated at the same times.
        """
        arr = np.asarray(t, dtype=float)
        tc = np.maximum(arr, 0.0)
        k = np.searchsorted(self._starts, tc, side="right") - 1
        k = np.clip(k, 0, len(self._starts) - 1)
        p, g = self._p[k], self._slopes[k]
        with np.errstate(invalid="ignore"):
            out = np.where(g == 0.0, p, p + g * (tc - self._starts[k]))
        return float(out) if out.ndim == 0 else out

    __call__ = value

    def expr(self, t, q=None):
        """The line pressure [Pa] as a CasADi expression of the time ``t`` [s].

        Parameters
        ----------
        t : casadi.SX, casadi.MX, casadi.DM or float
            Time since the pressure command [s]; a scalar symbol, typically the
            integrator's time.
        q : casadi.SX or casadi.MX, optional
            Symbols standing for :meth:`values` (segment starts [s], pressures [Pa]
            and slopes [Pa/s]). Given, the expression holds for every profile with
            as many segments, so a simulator built on it runs any of them.

        Returns
        -------
        casadi.SX, casadi.MX or casadi.DM
            Same type as ``t`` (DM for a float), built from ``casadi.if_else`` on the
            segments, exact at the breakpoints and without smoothing. Its derivative
            in ``t`` is the segment slope (zero on flat parts).
        """
        if not isinstance(t, (ca.SX, ca.MX, ca.DM)):
            t = ca.DM(t)
        kind = type(t)
        n = self.n_segments
        if q is None:
            S, P, G = ([float(v) for v in a] for a in (self._starts, self._p, self._slopes))
        else:
            S, P, G = ([q[i * n + k] for k in range(n)] for i in range(3))

        def segment(k):
            if q is None and G[k] == 0.0:
                return kind(P[k])
            return P[k] + G[k] * (t - S[k])  # with a zero slope exactly P[k]

        e = segment(n - 1)
        for k in range(n - 2, -1, -1):
            e = ca.if_else(t < S[k + 1], segment(k), e)
        if q is not None or G[0] != 0.0:  # hold the value at t = 0 before the command
            e = ca.if_else(t < 0.0, P[0], e)
        return e

    @property
    def n_segments(self) -> int:
        """Number of piecewise-linear segments (the structure :meth:`expr` with ``q`` depends on)."""
        return len(self._starts)

    @property
    def n_values(self) -> int:
        """Length of :meth:`values`: ``3 * n_segments``."""
        return 3 * self.n_segments

    def values(self) -> np.ndarray:
        """Segment starts [s], pressures at the starts [Pa] and slopes [Pa/s], concatenated."""
        return np.concatenate([self._starts, self._p, self._slopes]).astype(float)

    def function(self, name: str = "p_L") -> ca.Function:
        """A CasADi ``Function`` ``name(t) -> p_L`` built on :meth:`expr` (SX)."""
        t = ca.SX.sym("t")
        return ca.Function(name, [t], [self.expr(t)], ["t"], ["p_L"])

    # --- queries --------------------------------------------------------------------

    def breakpoints(self) -> list[float]:
        """Times > 0 [s] of every jump or kink, sorted; empty for a flat profile.

        Table points that lie on one straight line (to 1e-9 relative, the rounding
        of the slopes) are not kinks and are left out. A fixed-shape profile
        lists every knot after ``t = 0``, a zero jump or kink included.
        """
        return list(self._breaks)

    def max_pressure(self) -> float:
        """The highest pressure the profile reaches [Pa]."""
        return max(p for _, p, _ in self._levels())

    def min_pressure(self) -> float:
        """The lowest pressure the profile reaches [Pa]."""
        return min(p for _, p, _ in self._levels())

    def final_pressure(self) -> float:
        """The pressure held after the last breakpoint [Pa]."""
        return float(self._p[-1])

    def scaled(self, factor: float) -> "Profile":
        """The same profile with every pressure multiplied by ``factor`` (> 0) [-]."""
        if not (math.isfinite(factor) and factor > 0):
            raise InputError(f"{self.source}: pressure scale factor must be positive and finite, got {factor!r}")
        changes = {}
        for f in self._fields():
            v = getattr(self, f.name)
            if f.metadata["unit"] == "Pa":
                changes[f.name] = v * factor
            elif f.metadata["unit"] == "Pa[]":
                changes[f.name] = tuple(x * factor for x in v)
        return replace(self, **changes)

    def describe(self) -> str:  # pragma: no cover
        """One short human-readable line, e.g. ``"step 1 MPa to 4 MPa at 20 ms"``."""
        raise NotImplementedError

    def to_dict(self) -> dict:
        """``{"kind": ..., field: value}`` in SI units, plain floats and lists (JSON-ready).

        :func:`from_dict` reads it back.
        """
        out: dict[str, Any] = {"kind": self.kind}
        for f in self._fields():
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def to_toml(self) -> str:
        """The profile as the text of a profile file (one ``[profile]`` table)."""
        lines = ["[profile]", f'kind = "{self.kind}"']
        for f in self._fields():
            v = getattr(self, f.name)
            unit = f.metadata["unit"].rstrip("[]")
            if isinstance(v, tuple):
                lines.append(f"{f.name} = [{', '.join(repr(x) for x in v)}]  # {unit}")
            else:
                lines.append(f"{f.name} = {v!r}  # {unit}")
        return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Constant(Profile):
    """``p_L(t) = p``."""

    kind: ClassVar[str] = "constant"
    p: float = _spec("Pa", "line pressure")

    def _raw_segments(self):
        return [(0.0, self.p, 0.0)]

    def _levels(self):
        return [("profile.p", self.p, 0.0)]

    def describe(self):
        return f"constant {_mpa(self.p)}"


@dataclass(frozen=True)
class Step(Profile):
    """``p_initial`` for ``t < t_step``, then ``p_final``."""

    kind: ClassVar[str] = "step"
    p_initial: float = _spec("Pa", "pressure before the step")
    p_final: float = _spec("Pa", "pressure from the step on")
    t_step: float = _spec("s", "time of the step")

    def _raw_segments(self):
        return [(0.0, self.p_initial, 0.0), (self.t_step, self.p_final, 0.0)]

    def _levels(self):
        return [("profile.p_initial", self.p_initial, 0.0), ("profile.p_final", self.p_final, self.t_step)]

    def describe(self):
        return f"step {_mpa(self.p_initial)} to {_mpa(self.p_final)} at {_ms(self.t_step)}"


@dataclass(frozen=True)
class Ramp(Profile):
    """Hold ``p_initial`` until ``t_start``, straight line to ``p_final`` at ``t_end``, hold."""

    kind: ClassVar[str] = "ramp"
    p_initial: float = _spec("Pa", "pressure held until t_start")
    p_final: float = _spec("Pa", "pressure reached at t_end and held")
    t_start: float = _spec("s", "start of the ramp")
    t_end: float = _spec("s", "end of the ramp, > t_start")

    def _check(self):
        if self.t_end <= self.t_start:
            raise InputError(
                f"{self.source}: profile.t_end = {self.t_end:g} s must be greater than "
                f"profile.t_start = {self.t_start:g} s"
            )

    def _raw_segments(self):
        slope = (self.p_final - self.p_initial) / (self.t_end - self.t_start)
        return [(0.0, self.p_initial, 0.0), (self.t_start, self.p_initial, slope), (self.t_end, self.p_final, 0.0)]

    def _levels(self):
        return [("profile.p_initial", self.p_initial, 0.0), ("profile.p_final", self.p_final, self.t_end)]

    def describe(self):
        return f"ramp {_mpa(self.p_initial)} to {_mpa(self.p_final)} from {_ms(self.t_start)} to {_ms(self.t_end)}"


@dataclass(frozen=True)
class TwoLevel(Profile):
    """Boost at ``p_high`` for ``t < t_high``, then hold ``p_low``."""

    kind: ClassVar[str] = "two_level"
    p_high: float = _spec("Pa", "boost (fill) pressure")
    t_high: float = _spec("s", "duration of the boost")
    p_low: float = _spec("Pa", "pressure held after the boost")

    def _raw_segments(self):
        return [(0.0, self.p_high, 0.0), (self.t_high, self.p_low, 0.0)]

    def _levels(self):
        return [("profile.p_high", self.p_high, 0.0), ("profile.p_low", self.p_low, self.t_high)]

    def describe(self):
        return f"two-level {_mpa(self.p_high)} for {_ms(self.t_high)}, then {_mpa(self.p_low)}"


@dataclass(frozen=True)
class Table(Profile):
    """Piecewise linear through ``(times[i], pressures[i])``, holding the last value.

    ``times`` start at 0 and strictly increase.
    """

    kind: ClassVar[str] = "table"
    times: tuple = _spec("s[]", "breakpoint times, from 0, strictly increasing")
    pressures: tuple = _spec("Pa[]", "pressures at the breakpoint times")

    def _check(self):
        _check_knots(self, "the table", linear=True)

    def _raw_segments(self):
        return _linear_segments(self)

    def _levels(self):
        return _knot_levels(self)

    def describe(self):
        return (
            f"table of {len(self.times)} points over {_ms(self.times[0])} to {_ms(self.times[-1])}, "
            f"{_mpa(self.min_pressure())} to {_mpa(self.max_pressure())}"
        )


@dataclass(frozen=True)
class PiecewiseConstant(Profile):
    """``pressures[i]`` on ``[times[i], times[i+1])``, holding the last level; fixed shape.

    ``times`` (segment starts) start at 0 and strictly increase; one pressure per
    segment. Equal neighbouring levels stay separate segments, so
    :attr:`n_segments` is ``len(times)`` whatever the pressures.
    """

    kind: ClassVar[str] = "piecewise_constant"
    fixed_shape: ClassVar[bool] = True
    times: tuple = _spec("s[]", "segment start times, from 0, strictly increasing")
    pressures: tuple = _spec("Pa[]", "pressure of each segment")

    def _check(self):
        _check_knots(self, "the first segment", linear=False)

    def _raw_segments(self):
        return [(t, p, 0.0) for t, p in zip(self.times, self.pressures)]

    def _levels(self):
        return _knot_levels(self)

    def describe(self):
        return (
            f"piecewise constant, {len(self.times)} levels to {_ms(self.times[-1])}, "
            f"{_mpa(self.min_pressure())} to {_mpa(self.max_pressure())}"
        )


@dataclass(frozen=True)
class PiecewiseLinear(Table):
    """Linear between the knots ``(times[i], pressures[i])``, holding the last value; fixed shape.

    A :class:`Table` whose collinear knots and flat runs stay separate segments, so
    :attr:`n_segments` is ``len(times)`` whatever the pressures (the last segment is
    the hold). ``times`` start at 0 and strictly increase.
    """

    kind: ClassVar[str] = "piecewise_linear"
    fixed_shape: ClassVar[bool] = True
    times: tuple = _spec("s[]", "knot times, from 0, strictly increasing")
    pressures: tuple = _spec("Pa[]", "pressures at the knots")

    def _check(self):
        _check_knots(self, "the first knot", linear=True)

    def describe(self):
        return (
            f"piecewise linear, {len(self.times)} knots to {_ms(self.times[-1])}, "
            f"{_mpa(self.min_pressure())} to {_mpa(self.max_pressure())}"
        )


#: The signals an event-scheduled segment may start on: name -> (stage output, unit, the sensor it stands for).
#: Each is what a transmission controller measures; no hidden model state (ring angle, cone film) is one.
SENSED_SIGNALS = {
    "fork_position": ("x_sleeve", "m", "shift-fork position sensor: sleeve travel from neutral"),
    "slip": ("slip_sensed", "rad/s", "the two speed sensors: |input shaft 2 speed / gear-2 ratio - output "
                                     "shaft 2 speed|, the synchronizer slip as the controller sees it"),
    "line_pressure": ("p_L", "Pa", "line-pressure sensor: the regulated line pressure"),
}
#: Segment start that is the pressure command itself (the first segment's).
COMMAND_START = "command"
#: Start time of a segment whose event has not been detected [s]: later than any run.
NOT_YET_S = 1.0e6


@dataclass(frozen=True)
class Segment:
    """One segment of an :class:`EventScheduled` command.

    Attributes
    ----------
    start : str
        ``"command"`` (the first segment only) or a key of :data:`SENSED_SIGNALS`.
    direction : str
        ``"above"`` or ``"below"``: the segment starts once the sensed signal is at or
        beyond ``threshold`` ("" for the command).
    threshold : float
        In the signal's SI unit (m, rad/s, Pa); 0 for the command.
    times : tuple of float
        Knot times since the segment's start [s]: the first is 0, strictly increasing.
    pressures : tuple of float
        Line pressure at each knot [Pa]; linear between them, the last held.
    rate : float
        0 (default): the segment starts at its first knot, so the command jumps there if
        the command before it had another value. Positive [Pa/s]: the segment starts from
        the command's value at its start and ramps at this rate to ``pressures[0]``; its
        knots follow the ramp (the command stays continuous, for a regulator with a rate
        limit, whatever the segment before it was doing when the event came).
    """

    start: str
    direction: str
    threshold: float
    times: tuple
    pressures: tuple
    rate: float = 0.0

    def describe(self) -> str:
        if self.start == COMMAND_START:
            return "at the command"
        unit = SENSED_SIGNALS[self.start][1]
        ramp = f", ramping from the command at {self.rate / 1e6:g} MPa/s" if self.rate else ""
        return f"when {self.start} is {self.direction} {self.threshold:g} {unit}{ramp}"

    def pieces(self, p_now: float) -> list:
        """``(time since the start [s], pressure [Pa], slope [Pa/s])`` of each piece, the command being
        ``p_now`` [Pa] at the start: the ramp first when :attr:`rate` is set (zero width if none is needed)."""
        knots = _linear_segments(self)
        if not self.rate:
            return knots
        p0 = self.pressures[0]
        d = abs(p0 - p_now) / self.rate
        if d == 0.0:
            return [(0.0, p0, 0.0)] + knots
        return [(0.0, p_now, math.copysign(self.rate, p0 - p_now))] + [(t + d, p, g) for t, p, g in knots]

    def to_dict(self) -> dict:
        out: dict[str, Any] = {"start": self.start}
        if self.start != COMMAND_START:
            out[self.direction] = self.threshold
        if self.rate:
            out["rate"] = self.rate
        return {**out, "times": list(self.times), "pressures": list(self.pressures)}


@dataclass(frozen=True)
class EventScheduled(Profile):
    """A command whose segments start at events that a transmission controller senses.

    The controller samples its sensors every ``sample_period`` [s]. A segment after
    the first starts ``delay_samples`` sample periods after the first sample at which
    its signal (:data:`SENSED_SIGNALS`) is at or beyond its threshold, and only
    once the segment before it has started; within a segment the command is
    piecewise linear in the time since that start, its last value held until the
    next segment. The first segment starts at the command (``t = 0``). The detection
    itself runs in the simulator (:class:`dctctrl.schedule.Detector`).

    As a :class:`Profile` (``value``, ``expr``, ``values``) it is the command before
    any event: the first segment held for ever. Its ``values`` keep one entry per
    knot of every segment (and one for the ramp of a segment with a ``rate``), so one
    simulator built for it runs it through every event (``fixed_shape``).
    """

    kind: ClassVar[str] = "event_scheduled"
    fixed_shape: ClassVar[bool] = True
    sample_period: float = _spec("s", "controller sample period (the detection grid)")
    delay_samples: int = _spec("-", "sample periods between the detecting sample and the segment start")
    segments: tuple = _spec("segments", "the segments, in order")

    def __post_init__(self):
        src = self.source
        object.__setattr__(self, "sample_period", _check_time(self.sample_period, f"{src}: profile.sample_period"))
        if not self.sample_period > 0:
            raise InputError(f"{src}: profile.sample_period = {self.sample_period:g} s must be positive")
        d = self.delay_samples
        if isinstance(d, bool) or not isinstance(d, numbers.Integral) or not 0 <= d <= 100:
            raise InputError(f"{src}: profile.delay_samples = {d!r} must be an integer from 0 to 100")
        segs = self.segments
        if isinstance(segs, (list, tuple)) and segs and all(isinstance(g, Segment) for g in segs):
            segs = [g.to_dict() for g in segs]
        if not isinstance(segs, (list, tuple)) or not segs:
            raise InputError(f"{src}: profile.segments must be a non-empty array of tables ([[profile.segments]])")
        object.__setattr__(self, "segments", tuple(_segment(g, i, src) for i, g in enumerate(segs)))
        self._realise([0.0] + [None] * (len(self.segments) - 1))

    def _realise(self, starts) -> None:
        v = self.realised_values(starts)
        n = len(v) // 3
        object.__setattr__(self, "_starts", v[:n])
        object.__setattr__(self, "_p", v[n:2 * n])
        object.__setattr__(self, "_slopes", v[2 * n:])
        object.__setattr__(self, "_breaks", self.breakpoints_at(starts))

    def breakpoints_at(self, starts) -> tuple:
        """:meth:`breakpoints` [s] with the segments started at ``starts`` (None: not yet): every knot after
        the first of the segments started so far."""
        v = self.realised_values(starts)
        return tuple(float(s) for s in v[1:len(v) // 3] if s < NOT_YET_S)

    def realised_values(self, starts) -> np.ndarray:
        """:meth:`values` with the segments started at ``starts`` [s] (None: not yet).

        Knots of a segment that lie at or after the start of the next one are cut
        there (zero width), so the starts stay sorted and the structure is fixed. A
        segment with a :attr:`Segment.rate` ramps from the command's value just before
        its start (the left limit, whatever started there).
        """
        S, P, G = [], [], []
        for k, (seg, s0) in enumerate(zip(self.segments, starts)):
            s0 = NOT_YET_S if s0 is None else float(s0)
            nxt = starts[k + 1] if k + 1 < len(starts) and starts[k + 1] is not None else math.inf
            if s0 < NOT_YET_S and seg.rate:
                i = max([j for j in range(len(S)) if S[j] < s0], default=0)  # the piece just before s0
                p_now = P[i] + G[i] * (s0 - S[i]) if G[i] and S[i] < s0 else P[i]
            else:
                p_now = seg.pressures[0]
            for tj, pj, gj in seg.pieces(p_now):
                S.append(min(s0 + tj, nxt) if s0 < NOT_YET_S else NOT_YET_S)
                P.append(pj)
                G.append(gj)
        return np.array(S + P + G, dtype=float)

    def _levels(self):
        return [(f"profile.segments[{k}].pressures[{j}]", p, t)
                for k, g in enumerate(self.segments) for j, (t, p) in enumerate(zip(g.times, g.pressures))]

    def scaled(self, factor: float) -> "EventScheduled":
        if not (math.isfinite(factor) and factor > 0):
            raise InputError(f"{self.source}: pressure scale factor must be positive and finite, got {factor!r}")
        segs = tuple(replace(g, pressures=tuple(p * factor for p in g.pressures), rate=g.rate * factor)
                     for g in self.segments)
        return replace(self, segments=segs)

    def describe(self) -> str:
        return (f"event-scheduled, {len(self.segments)} segments ({', '.join(g.describe() for g in self.segments)}),"
                f" sampled every {_ms(self.sample_period)}")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "sample_period": self.sample_period, "delay_samples": self.delay_samples,
                "segments": [g.to_dict() for g in self.segments]}

    def to_toml(self) -> str:
        lines = ["[profile]", f'kind = "{self.kind}"', f"sample_period = {self.sample_period!r}  # s",
                 f"delay_samples = {self.delay_samples}"]
        for g in self.segments:
            lines += ["", "[[profile.segments]]", f'start = "{g.start}"']
            if g.start != COMMAND_START:
                lines.append(f"{g.direction} = {g.threshold!r}  # {SENSED_SIGNALS[g.start][1]}")
            if g.rate:
                lines.append(f"rate = {g.rate!r}  # Pa/s, from the command's value at the start")
            lines.append(f"times = [{', '.join(repr(x) for x in g.times)}]  # s")
            lines.append(f"pressures = [{', '.join(repr(x) for x in g.pressures)}]  # Pa")
        return "\n".join(lines) + "\n"


def _segment(data: Any, k: int, src: str) -> Segment:
    """Validate one ``[[profile.segments]]`` table."""
    where = f"{src}: profile.segments[{k}]"
    if not isinstance(data, dict):
        raise InputError(f"{where} must be a table")
    start = data.get("start", COMMAND_START if k == 0 else None)
    allowed = [COMMAND_START] if k == 0 else list(SENSED_SIGNALS)
    if start not in allowed:
        raise InputError(f"{where}.start = {start!r} must be {' or '.join(repr(a) for a in allowed)}"
                         + (" (the first segment starts at the command)" if k == 0 else ""))
    keys = {"start", "times", "pressures"} | ({"above", "below", "rate"} if start != COMMAND_START else set())
    for key in data:
        if key not in keys:
            raise InputError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(keys))})")
    direction, threshold = "", 0.0
    if start != COMMAND_START:
        given = [d for d in ("above", "below") if d in data]
        if len(given) != 1:
            raise InputError(f"{where}: give exactly one of 'above' or 'below' (the threshold of {start}, "
                             f"{SENSED_SIGNALS[start][1]})")
        direction = given[0]
        threshold = data[direction]
        if start == "line_pressure" and isinstance(threshold, str):
            threshold = parse_pressure(threshold, f"{where}.{direction}")
        if isinstance(threshold, bool) or not isinstance(threshold, numbers.Real) or not math.isfinite(threshold):
            raise InputError(f"{where}.{direction} = {threshold!r} must be a finite number "
                             f"[{SENSED_SIGNALS[start][1]}]")
        threshold = float(threshold)
        if start == "slip" and threshold < 0:
            raise InputError(f"{where}.{direction} = {threshold:g} rad/s: the sensed slip is a magnitude, >= 0")
    for key in ("times", "pressures"):
        if key not in data:
            raise InputError(f"{where}: missing '{key}'")
    times = tuple(_check_time(v, f"{where}.times[{i}]") for i, v in enumerate(_check_list(data["times"],
                                                                                          f"{where}.times", "s")))
    pressures = tuple(_check_pressure(v, f"{where}.pressures[{i}]")
                      for i, v in enumerate(_check_list(data["pressures"], f"{where}.pressures", "Pa")))
    _check_knots(_Knots(times, pressures, where), "the segment", linear=True)
    rate = data.get("rate", 0.0)
    if "rate" in data and (isinstance(rate, bool) or not isinstance(rate, numbers.Real)
                           or not (math.isfinite(rate) and rate > 0)):
        raise InputError(f"{where}.rate = {rate!r} must be a positive number [Pa/s] (the ramp from the "
                         "command's value at the segment's start)")
    return Segment(start, direction, threshold, times, pressures, float(rate))


@dataclass(frozen=True)
class _Knots:
    """The knots of one segment, for :func:`_check_knots` (which names ``source: profile.times``)."""

    times: tuple
    pressures: tuple
    source: str


def _check_knots(prof, first: str, linear: bool) -> None:
    """``times`` from 0, strictly increasing, one pressure each; with ``linear``, finite slopes between them."""
    src, t, p = prof.source, prof.times, prof.pressures
    if len(p) != len(t):
        raise InputError(
            f"{src}: profile.pressures has {len(p)} values but profile.times has {len(t)}; they must match"
        )
    if t[0] != 0.0:
        raise InputError(
            f"{src}: profile.times[0] = {t[0]:g} s must be 0 ({first} starts at the pressure command)"
        )
    for i in range(1, len(t)):
        if t[i] <= t[i - 1]:
            raise InputError(
                f"{src}: profile.times[{i}] = {t[i]:g} s is not greater than "
                f"profile.times[{i - 1}] = {t[i - 1]:g} s; times must strictly increase"
            )
    if linear:
        for i in range(1, len(t)):
            if not math.isfinite((p[i] - p[i - 1]) / (t[i] - t[i - 1])):
                raise InputError(
                    f"{src}: profile.times[{i}] = {t[i]!r} s is too close to profile.times[{i - 1}] = "
                    f"{t[i - 1]!r} s: the slope between them is not a finite number of Pa/s"
                )


def _linear_segments(prof):
    t, p = prof.times, prof.pressures
    segs = [(t[i], p[i], (p[i + 1] - p[i]) / (t[i + 1] - t[i])) for i in range(len(t) - 1)]
    return segs + [(t[-1], p[-1], 0.0)]


def _knot_levels(prof):
    return [(f"profile.pressures[{i}]", p, t) for i, (t, p) in enumerate(zip(prof.times, prof.pressures))]


#: Relative rounding within which two segments are one line (the slopes of knot differences carry it).
LINE_RTOL = 1e-9


def _continues(prev, start: float, p: float, g: float, rtol: float = LINE_RTOL) -> bool:
    """Whether the segment ``(start, p, g)`` goes on the line of ``prev = (start, p, slope)``
    (no jump and no kink beyond rounding), so that the structure of a profile does not
    depend on the rounding of its values (a scaled copy has as many segments)."""
    s0, p0, g0 = prev
    if g0 == 0.0:  # the left limit is exact: any difference is a jump
        jump = p != p0
    else:  # the left limit carries rounding
        left = p0 + g0 * (start - s0)
        jump = abs(p - left) > rtol * max(abs(p), abs(p0), abs(left))
    return not jump and abs(g - g0) <= rtol * max(abs(g), abs(g0))


def _normalise(segs):
    """Drop zero-width segments and merge continuations, so starts are breakpoints."""
    out: list[list[float]] = []
    for start, p, g in segs:
        if out and out[-1][0] == start:  # the previous segment has zero width
            out.pop()
        if out and _continues(out[-1], start, p, g):
            continue  # same line goes on: no jump, no kink
        out.append([start, p, g])
    return [s for s, _, _ in out], [p for _, p, _ in out], [g for _, _, g in out]


#: kind -> class.
KINDS: dict[str, type[Profile]] = {
    cls.kind: cls for cls in (Constant, Step, Ramp, TwoLevel, Table, PiecewiseConstant, PiecewiseLinear,
                              EventScheduled)
}


# ----------------------------------------------------------------------------- factories


def constant(p: float | str, *, source: str = "<memory>") -> Constant:
    """``p_L(t) = p`` [Pa]; ``p`` may be a string with a unit (``"2MPa"``)."""
    return Constant(p, source=source)


def from_pressure(p: float | str, *, source: str = "<memory>") -> Constant:
    """The constant profile at ``p`` [Pa] (a ``--pressure`` option, a sweep point)."""
    return Constant(p, source=source)


def step(p_initial: float | str, p_final: float | str, t_step: float, *, source: str = "<memory>") -> Step:
    """``p_initial`` [Pa] for ``t < t_step`` [s], then ``p_final`` [Pa]."""
    return Step(p_initial, p_final, t_step, source=source)


def ramp(
    p_initial: float | str, p_final: float | str, t_start: float, t_end: float, *, source: str = "<memory>"
) -> Ramp:
    """Hold ``p_initial`` [Pa], line to ``p_final`` [Pa] over ``[t_start, t_end]`` [s], hold."""
    return Ramp(p_initial, p_final, t_start, t_end, source=source)


def two_level(p_high: float | str, t_high: float, p_low: float | str, *, source: str = "<memory>") -> TwoLevel:
    """Boost at ``p_high`` [Pa] for ``t < t_high`` [s], then hold ``p_low`` [Pa]."""
    return TwoLevel(p_high, t_high, p_low, source=source)


def table(times, pressures, *, source: str = "<memory>") -> Table:
    """Piecewise linear through ``(times [s], pressures [Pa])``, holding the last value."""
    return Table(times, pressures, source=source)


def piecewise_constant(times, pressures, *, source: str = "<memory>") -> PiecewiseConstant:
    """``pressures[i]`` [Pa] from ``times[i]`` [s] on, one segment per level (fixed shape)."""
    return PiecewiseConstant(times, pressures, source=source)


def piecewise_linear(times, pressures, *, source: str = "<memory>") -> PiecewiseLinear:
    """Linear through the knots ``(times [s], pressures [Pa])``, one segment per knot (fixed shape)."""
    return PiecewiseLinear(times, pressures, source=source)


# ----------------------------------------------------------------------------- files


def from_dict(data: Any, source: str = "<memory>") -> Profile:
    """Validate the contents of a ``[profile]`` table (or :meth:`Profile.to_dict`).

    Raises
    ------
    InputError
        One line naming ``source`` and the field (``profile.kind``, ``profile.t_end``).
    """
    if not isinstance(data, dict):
        raise InputError(f"{source}: [profile] must be a table, got {type(data).__name__}")
    if "kind" not in data:
        raise InputError(f"{source}: missing 'profile.kind' (one of {', '.join(KINDS)})")
    kind = data["kind"]
    if not isinstance(kind, str) or kind not in KINDS:
        raise InputError(f"{source}: profile.kind = {kind!r} is not one of {', '.join(KINDS)}")
    cls = KINDS[kind]
    known = {f.name: f for f in cls._fields()}
    for key in data:
        if key != "kind" and key not in known:
            raise InputError(
                f"{source}: unknown key 'profile.{key}' for kind '{kind}' (known: {', '.join(known)})"
            )
    for name, f in known.items():
        if name not in data:
            unit = f.metadata["unit"].rstrip("[]")
            raise InputError(f"{source}: missing 'profile.{name}' [{unit}] for kind '{kind}'")
    return cls(**{name: data[name] for name in known}, source=source)


def load_profile(path: str | Path) -> Profile:
    """Load and validate a profile file.

    Parameters
    ----------
    path : str or Path
        TOML file with one table ``[profile]``; see ``controllers/*.toml``.

    Returns
    -------
    Profile
        With ``source`` set to the path.

    Raises
    ------
    InputError
        One line naming the file and the offending field.
    """
    path = Path(path)
    source = str(path)
    data = read_toml(path, "profile file")
    for key in data:
        if key != "profile":
            raise InputError(f"{source}: unknown table [{key}]; a profile file holds one table [profile]")
    if "profile" not in data:
        raise InputError(f"{source}: missing table [profile]")
    return from_dict(data["profile"], source=source)


def resolve_profile(profile: str | Path) -> Path:
    """Map a profile argument (a name in ``controllers/`` or a path) to a file."""
    return resolve_named(profile, CONTROLLERS_DIR)


def check_limit(profile: Profile, p_max: float, source: str | None = None) -> None:
    """Reject a profile that exceeds the actuator's line-pressure limit.

    Parameters
    ----------
    profile : Profile
        The profile to check; every pressure level (or table point) counts.
    p_max : float
        Highest admissible line pressure [Pa], finite and >= 0.
    source : str, optional
        What to name in the message (a file, an option); defaults to
        ``profile.source``.

    Raises
    ------
    InputError
        One line naming the source, the highest offending field and ``p_max`` in MPa.
    """
    source = profile.source if source is None else source
    if isinstance(p_max, bool) or not isinstance(p_max, numbers.Real) or not math.isfinite(p_max) or p_max < 0:
        raise InputError(f"{source}: p_max = {p_max!r} must be a finite pressure >= 0 Pa")
    name, p, t = max(profile._levels(), key=lambda level: level[1])
    if p > p_max:
        a, b = _distinct(p / 1e6, p_max / 1e6)
        at = f" at t = {_ms(t)}" if profile.kind in _KNOT_KINDS else ""
        raise InputError(f"{source}: {name} = {a} MPa{at} exceeds the line-pressure limit p_max = {b} MPa")


_KNOT_KINDS = ("table", "piecewise_constant", "piecewise_linear")


def _distinct(a: float, b: float) -> tuple[str, str]:
    """Format two different numbers with just enough digits to tell them apart."""
    for digits in range(4, 18):
        sa, sb = f"{a:.{digits}g}", f"{b:.{digits}g}"
        if sa != sb:
            return sa, sb
    return repr(a), repr(b)  # pragma: no cover


__all__ = [
    "CONTROLLERS_DIR",
    "KINDS",
    "PRESSURE_UNITS",
    "Constant",
    "EventScheduled",
    "PiecewiseConstant",
    "PiecewiseLinear",
    "Profile",
    "Ramp",
    "Step",
    "Table",
    "TwoLevel",
    "check_limit",
    "constant",
    "from_dict",
    "from_pressure",
    "load_profile",
    "parse_pressure",
    "piecewise_constant",
    "piecewise_linear",
    "ramp",
    "resolve_profile",
    "step",
    "table",
    "two_level",
]
