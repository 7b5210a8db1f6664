"""Line-pressure profiles (``dctctrl.profiles``).

* ``expr`` (CasADi, SX and MX) and ``value`` (numpy) agree bit for bit at random
  times, exactly at the breakpoints and one ulp either side of them, with the
  profile's numbers as constants and with them as the symbols ``q = values()``;
* one expression ``expr(t, q)`` serves every fixed-shape profile with as many
  knots: evaluated at another profile's ``values()`` it gives that profile's
  ``value`` bit for bit, and the shape (``n_segments``) depends only on the knot
  count, never on the values (equal levels, collinear knots);
* the breakpoints are exactly the jumps and kinks: the profile is linear between
  them, and changes value or slope at each of them (fixed-shape kinds: every
  knot after 0, a zero jump or kink included);
* every class of bad input raises :class:`InputError` with a one-line message that
  names the field and the file;
* :func:`parse_pressure` accepts and rejects the documented forms;
* :func:`check_limit`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import tomllib

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dctctrl import profiles as P
from dctctrl.errors import InputError
from dctctrl.profiles import check_limit, load_profile, parse_pressure

EXAMPLES = ["constant_2mpa", "step", "ramp", "two_level", "table", "piecewise_constant", "piecewise_linear"]
FIXED = (P.piecewise_constant, P.piecewise_linear)

# ----------------------------------------------------------------------------- strategies

# realistic magnitudes: 0 or 1 Pa .. 20 MPa, and 0 or 1 us .. 100 ms
pressure = st.one_of(
    st.floats(1.0, 20e6, allow_nan=False, allow_infinity=False),
    st.sampled_from([0.0, 1e6, 2e6, 5e6, 10e6]),
)
time = st.one_of(st.just(0.0), st.floats(1e-6, 0.1, allow_nan=False, allow_infinity=False))


@st.composite
def tables(draw):
    steps = draw(st.lists(st.floats(1e-4, 0.03), min_size=0, max_size=8))
    times = [0.0]
    for dt in steps:
        times.append(times[-1] + dt)
    # repeated values give flat parts and collinear points, which are not kinks
    ps = draw(st.lists(st.sampled_from([0.0, 1e6, 2e6, 3e6]) | pressure, min_size=len(times), max_size=len(times)))
    return P.table(times, ps)


@st.composite
def ramps(draw):
    t0 = draw(time)
    t1 = t0 + draw(st.floats(1e-5, 0.06))
    return P.ramp(draw(pressure), draw(pressure), t0, t1)


@st.composite
def knot_times(draw, n):
    times = [0.0]
    for dt in draw(st.lists(st.floats(1e-4, 0.03), min_size=n - 1, max_size=n - 1)):
        times.append(times[-1] + dt)
    return times


@st.composite
def fixed_shapes(draw, n=None, kinds=FIXED):
    """A piecewise-constant or piecewise-linear profile; repeated values are likely."""
    n = draw(st.integers(1, 8)) if n is None else n
    ps = draw(st.lists(st.sampled_from([0.0, 1e6, 2e6, 3e6]) | pressure, min_size=n, max_size=n))
    return draw(st.sampled_from(kinds))(draw(knot_times(n)), ps)


merging = st.one_of(
    st.builds(P.constant, pressure),
    st.builds(P.step, pressure, pressure, time),
    ramps(),
    st.builds(P.two_level, pressure, time, pressure),
    tables(),
)
profiles = st.one_of(merging, fixed_shapes())

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def casadi_values(profile, ts, sym=ca.SX):
    t = sym.sym("t")
    f = ca.Function("f", [t], [profile.expr(t)])
    fm = f.map(len(ts))
    return np.array(fm(np.asarray(ts, dtype=float).reshape(1, -1))).ravel()


def symbolic_values(built, ts, values, sym=ca.SX):
    """``built.expr(t, q)`` (q symbolic, as the simulator builds it) evaluated at ``q = values``."""
    t, q = sym.sym("t"), sym.sym("q", built.n_values)
    f = ca.Function("f", [t, q], [built.expr(t, q)]).map(len(ts))
    return np.array(f(np.asarray(ts, dtype=float).reshape(1, -1), np.asarray(values, dtype=float))).ravel()


def probe_times(profile, rng):
    bps = profile.breakpoints()
    end = (bps[-1] if bps else 0.05) * 1.5 + 1e-3
    ts = list(rng.uniform(0.0, end, 40)) + [0.0, end, -0.01]
    for b in bps:
        ts += [b, np.nextafter(b, -np.inf), np.nextafter(b, np.inf)]
    return np.array(ts)


# ----------------------------------------------------------------------------- expr == value


@FAST
@given(profiles, st.integers(0, 2**32 - 1))
def test_expr_and_value_agree_exactly(profile, seed):
    ts = probe_times(profile, np.random.default_rng(seed))
    v = profile.value(ts)
    assert v.shape == ts.shape
    np.testing.assert_array_equal(casadi_values(profile, ts, ca.SX), v)
    np.testing.assert_array_equal(casadi_values(profile, ts, ca.MX), v)
    # the simulator's route: the profile's numbers as parameters q = values()
    assert profile.values().shape == (profile.n_values,) == (3 * profile.n_segments,)
    np.testing.assert_array_equal(symbolic_values(profile, ts, profile.values(), ca.SX), v)
    np.testing.assert_array_equal(symbolic_values(profile, ts, profile.values(), ca.MX), v)
    # scalar route, float and DM arguments
    for t in ts[-6:]:
        assert profile.value(float(t)) == v[list(ts).index(t)]
        assert float(profile.expr(float(t))) == profile.value(float(t))


@FAST
@given(profiles)
def test_values_stay_within_levels(profile):
    ts = probe_times(profile, np.random.default_rng(0))
    v = profile.value(ts)
    lo, hi = profile.min_pressure(), profile.max_pressure()
    tol = 1e-12 * max(hi, 1.0)
    assert np.all(v >= lo - tol) and np.all(v <= hi + tol)
    assert profile.value(1e3) == profile.final_pressure()
    assert profile.value(-1.0) == profile.value(0.0)


def test_exact_at_breakpoints():
    s = P.step(1e6, 4e6, 0.02)
    assert s.value(0.02) == 4e6 and s.value(np.nextafter(0.02, 0)) == 1e6  # right-continuous
    r = P.ramp(1.1e6, 6.3e6, 0.0051, 0.0397)
    assert r.value(0.0051) == 1.1e6 and r.value(0.0397) == 6.3e6
    assert r.value(0.5 * (0.0051 + 0.0397)) == pytest.approx(0.5 * (1.1e6 + 6.3e6), rel=1e-12)
    w = P.two_level(8e6, 0.01, 2e6)
    assert w.value(0.01) == 2e6 and w.value(0.00999) == 8e6
    times = [0.0, 0.0033, 0.0171, 0.043]
    ps = [6.1e6, 2.7e6, 3.3e6, 0.9e6]
    tb = P.table(times, ps)
    assert [tb.value(t) for t in times] == ps
    assert float(tb.expr(ca.DM(0.0171))) == 3.3e6
    assert tb.value(10.0) == 0.9e6


def test_expr_types_and_derivative():
    r = P.ramp(1e6, 5e6, 0.01, 0.03)
    for sym in (ca.SX, ca.MX):
        t = sym.sym("t")
        e = r.expr(t)
        assert isinstance(e, sym)
        f = ca.Function("f", [t], [ca.jacobian(e, t)])
        assert float(f(0.02)) == pytest.approx(2e8)
        assert float(f(0.005)) == 0.0 and float(f(0.05)) == 0.0
    c = P.constant(2e6)
    assert isinstance(c.expr(ca.SX.sym("t")), ca.SX) and isinstance(c.expr(ca.MX.sym("t")), ca.MX)
    assert float(c.function()(0.3)) == 2e6
    assert float(P.from_pressure("2MPa")(0.1)) == 2e6


# ----------------------------------------------------------------------------- fixed shapes


@FAST
@given(st.integers(1, 8).flatmap(lambda n: st.tuples(fixed_shapes(n), fixed_shapes(n))), st.integers(0, 2**32 - 1))
def test_one_expression_serves_every_profile_of_a_shape(pair, seed):
    """Built once on A (any values, either fixed-shape kind), ``expr(t, q)`` at B's values is B, bit for bit."""
    a, b = pair
    assert a.n_segments == b.n_segments == len(a.times) and a.n_values == b.n_values == 3 * len(a.times)
    ts = probe_times(b, np.random.default_rng(seed))
    np.testing.assert_array_equal(symbolic_values(a, ts, b.values(), ca.SX), b.value(ts))
    np.testing.assert_array_equal(symbolic_values(a, ts, b.values(), ca.MX), b.value(ts))


@FAST
@given(st.integers(1, 8).flatmap(knot_times), st.sampled_from([0.0, 2e6]), st.sampled_from(FIXED))
def test_shape_depends_only_on_the_knot_count(times, level, make):
    """All levels equal (a flat profile): still one segment per knot, every knot after 0 a breakpoint."""
    prof = make(times, [level] * len(times))
    assert prof.n_segments == len(times) and prof.breakpoints() == times[1:]
    assert np.all(prof.value(probe_times(prof, np.random.default_rng(0))) == level)
    # the merging table of the same points has one segment
    assert P.table(times, [level] * len(times)).n_segments == 1


def test_fixed_shapes_by_example():
    pc = P.piecewise_constant([0.0, 0.01, 0.02, 0.03], [8e6, 4e6, 4e6, 2e6])
    assert pc.n_segments == 4 and pc.breakpoints() == [0.01, 0.02, 0.03]
    assert [pc.value(t) for t in (0.0, 0.00999, 0.01, 0.02, 0.025, 0.03, 1.0)] == [8e6, 8e6, 4e6, 4e6, 4e6, 2e6, 2e6]
    assert pc.value(np.nextafter(0.03, 0)) == 4e6 and pc.value(-1.0) == 8e6  # right-continuous, held before 0
    assert list(pc.values()) == [0.0, 0.01, 0.02, 0.03, 8e6, 4e6, 4e6, 2e6, 0.0, 0.0, 0.0, 0.0]
    pl = P.piecewise_linear([0.0, 0.25, 0.5, 0.75], [1e6, 2e6, 3e6, 3e6])  # exactly collinear, then flat
    assert pl.n_segments == 4 and pl.breakpoints() == [0.25, 0.5, 0.75]
    assert [pl.value(t) for t in pl.times] == list(pl.pressures)
    assert pl.value(0.375) == 2.5e6 and pl.value(0.6) == 3e6 and pl.value(9.0) == 3e6
    assert list(pl.values()[8:]) == [4e6, 4e6, 0.0, 0.0]  # slopes [Pa/s]; the last segment holds
    tb = P.table(pl.times, pl.pressures)
    assert tb.n_segments == 2 and tb.breakpoints() == [0.5]
    np.testing.assert_array_equal(tb.value(np.linspace(0, 1, 41)), pl.value(np.linspace(0, 1, 41)))
    # one knot: a constant
    one = P.piecewise_linear([0.0], [2e6])
    assert one.n_segments == 1 and one.breakpoints() == [] and one.value(0.5) == 2e6
    # scaling keeps the shape, also where the table would merge differently
    assert pc.scaled(1.5).n_segments == 4 and pc.scaled(1.5).value(0.015) == 6e6
    assert P.piecewise_constant([0.0, 0.01], [0.0, 0.0]).scaled(2.0).n_segments == 2


# ----------------------------------------------------------------------------- breakpoints


def test_breakpoints_by_kind():
    assert P.constant(2e6).breakpoints() == []
    assert P.step(1e6, 4e6, 0.02).breakpoints() == [0.02]
    assert P.step(1e6, 1e6, 0.02).breakpoints() == []  # no jump
    assert P.step(1e6, 4e6, 0.0).breakpoints() == []  # jump at t = 0 only
    assert P.ramp(1e6, 6e6, 0.005, 0.04).breakpoints() == [0.005, 0.04]
    assert P.ramp(1e6, 6e6, 0.0, 0.04).breakpoints() == [0.04]
    assert P.ramp(3e6, 3e6, 0.005, 0.04).breakpoints() == []
    assert P.two_level(8e6, 0.01, 2e6).breakpoints() == [0.01]
    assert P.two_level(8e6, 0.0, 2e6).breakpoints() == []
    assert P.two_level(8e6, 0.0, 2e6).value(0.0) == 2e6
    # flat runs and collinear points are no kinks; the last point is one if the slope ends there
    tb = P.table([0.0, 0.01, 0.02, 0.03, 0.04, 0.05], [2e6, 2e6, 4e6, 6e6, 6e6, 6e6])
    assert tb.breakpoints() == [0.01, 0.03]  # 0.02 is collinear only up to rounding of 0.03 - 0.02
    assert [tb.value(t) for t in tb.times] == list(tb.pressures)  # still exact at every point
    tb = P.table([0.0, 0.25, 0.5, 0.75], [1e6, 2e6, 3e6, 3e6])  # exactly collinear
    assert tb.breakpoints() == [0.5]
    assert P.table([0.0, 0.01], [1e6, 3e6]).breakpoints() == [0.01]
    assert P.table([0.0], [1e6]).breakpoints() == []


@FAST
@given(profiles, st.integers(0, 2**32 - 1))
def test_breakpoints_are_the_kinks(profile, seed):
    bps = profile.breakpoints()
    if profile.fixed_shape:  # every knot after 0, also where the jump or kink is zero
        assert bps == list(profile.times[1:])
    assert bps == sorted(bps) and len(set(bps)) == len(bps) and all(b > 0 for b in bps)
    knots = [0.0] + bps + [(bps[-1] if bps else 0.0) + 0.1]
    rng = np.random.default_rng(seed)
    scale = max(profile.max_pressure(), 1.0)
    # linear between consecutive breakpoints (and flat after the last one)
    for a, b in zip(knots, knots[1:]):
        x = np.sort(rng.uniform(a, b, 3))
        x = np.clip(x, a, np.nextafter(b, -np.inf))
        lin = profile.value(a) + (profile.value(np.nextafter(b, -np.inf)) - profile.value(a)) * (x - a) / (b - a)
        np.testing.assert_allclose(profile.value(x), lin, rtol=0, atol=1e-8 * scale)
    tail = np.linspace(knots[-2], knots[-1], 5)
    assert np.all(profile.value(tail) == profile.final_pressure())
    # a jump or a change of slope at each breakpoint
    for i, b in enumerate(bps):
        a, c = knots[i], knots[i + 2]
        h = 0.25 * min(b - a, c - b)
        left = profile.value(np.nextafter(b, -np.inf))
        right = profile.value(b)
        slope_left = (left - profile.value(b - h)) / h
        slope_right = (profile.value(b + h) - right) / h
        jump = right != left
        if profile.fixed_shape:
            continue  # a knot need not bend
        if not jump and abs(profile.value(b + h) - profile.value(b - h)) <= 1e-12 * scale:
            continue  # a slope change below float resolution (a ramp of a few ulps)
        kink = abs(slope_right - slope_left) > 1e-7 * max(abs(slope_left), abs(slope_right))
        assert jump or kink, (profile, b)


# ----------------------------------------------------------------------------- describe, dicts, files


@pytest.mark.parametrize("name", EXAMPLES)
def test_examples_load(name):
    path = P.resolve_profile(name)
    assert path == P.CONTROLLERS_DIR / f"{name}.toml"
    prof = load_profile(path)
    assert prof.source == str(path)
    assert 1e6 <= prof.max_pressure() <= 10e6
    assert all(0.005 <= b <= 0.06 for b in prof.breakpoints())
    text = prof.describe()
    assert "\n" not in text and len(text) < 80 and "MPa" in text
    d = prof.to_dict()
    assert d["kind"] == prof.kind
    assert P.from_dict(json.loads(json.dumps(d))) == prof
    assert pickle.loads(pickle.dumps(prof)) == prof


def test_example_values():
    assert load_profile(P.resolve_profile("constant_2mpa")) == P.constant(2e6)
    assert load_profile(P.resolve_profile("two_level")) == P.two_level(8e6, 0.01, 2e6)
    assert load_profile(P.resolve_profile("ramp")) == P.ramp(1e6, 6e6, 0.005, 0.04)
    pc = load_profile(P.resolve_profile("piecewise_constant"))
    assert pc == P.piecewise_constant([0.0, 0.005, 0.01, 0.02], [8e6, 5e6, 5e6, 3e6]) and pc.n_segments == 4
    pl = load_profile(P.resolve_profile("piecewise_linear"))
    assert pl == P.piecewise_linear([0.0, 0.005, 0.01, 0.02, 0.04], [8e6, 8e6, 5e6, 5e6, 6e6]) and pl.n_segments == 5


@FAST
@given(profiles)
def test_toml_round_trip(tmp_path_factory, profile):
    path = tmp_path_factory.mktemp("p") / "p.toml"
    path.write_text(profile.to_toml())
    back = load_profile(path)
    assert back == profile and type(back) is type(profile)
    assert np.array_equal(back.values(), profile.values())  # the same shape and numbers, to the bit
    np.testing.assert_array_equal(back.value(np.linspace(0, 0.2, 50)), profile.value(np.linspace(0, 0.2, 50)))


def test_describe():
    assert P.constant(2e6).describe() == "constant 2 MPa"
    assert P.step(1e6, 4e6, 0.02).describe() == "step 1 MPa to 4 MPa at 20 ms"
    assert P.ramp(1e6, 6e6, 0.005, 0.04).describe() == "ramp 1 MPa to 6 MPa from 5 ms to 40 ms"
    assert P.two_level(8e6, 0.01, 2e6).describe() == "two-level 8 MPa for 10 ms, then 2 MPa"
    assert P.table([0, 0.06], [1e6, 3e6]).describe() == "table of 2 points over 0 ms to 60 ms, 1 MPa to 3 MPa"
    assert (P.piecewise_constant([0, 0.01, 0.02], [8e6, 2e6, 2e6]).describe()
            == "piecewise constant, 3 levels to 20 ms, 2 MPa to 8 MPa")
    assert (P.piecewise_linear([0, 0.01, 0.04], [1e6, 5e6, 3e6]).describe()
            == "piecewise linear, 3 knots to 40 ms, 1 MPa to 5 MPa")


def test_pressure_strings_in_files(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text('[profile]\nkind = "table"\ntimes = [0, 0.01]\npressures = ["20 bar", "1500kPa"]\n')
    assert load_profile(path) == P.table([0.0, 0.01], [2e6, 1.5e6])


# ----------------------------------------------------------------------------- bad input

GOOD = {
    "constant": 'kind = "constant"\np = 2.0e6\n',
    "step": 'kind = "step"\np_initial = 1.0e6\np_final = 4.0e6\nt_step = 0.02\n',
    "ramp": 'kind = "ramp"\np_initial = 1.0e6\np_final = 6.0e6\nt_start = 0.005\nt_end = 0.04\n',
    "two_level": 'kind = "two_level"\np_high = 8.0e6\nt_high = 0.01\np_low = 2.0e6\n',
    "table": 'kind = "table"\ntimes = [0.0, 0.01, 0.02]\npressures = [6e6, 3e6, 3e6]\n',
    "piecewise_constant": 'kind = "piecewise_constant"\ntimes = [0.0, 0.01, 0.02]\npressures = [6e6, 3e6, 3e6]\n',
    "piecewise_linear": 'kind = "piecewise_linear"\ntimes = [0.0, 0.01, 0.02]\npressures = [6e6, 3e6, 3e6]\n',
}


def edit(kind, key, value):
    """The good [profile] body of ``kind`` with ``key = value`` set (None removes it)."""
    lines = [ln for ln in GOOD[kind].splitlines() if not ln.startswith(f"{key} =")]
    if value is not None:
        lines.append(f"{key} = {value}")
    return "[profile]\n" + "\n".join(lines) + "\n"


BAD = [
    # (id, file text, field named in the message)
    ("unknown key", edit("step", "t_stop", "0.02"), "profile.t_stop"),
    ("key of another kind", edit("constant", "t_step", "0.02"), "profile.t_step"),
    ("missing key", edit("ramp", "t_end", None), "profile.t_end"),
    ("missing kind", edit("ramp", "kind", None), "profile.kind"),
    ("unknown kind", edit("ramp", "kind", '"rmap"'), "profile.kind"),
    ("kind not a string", edit("ramp", "kind", "3"), "profile.kind"),
    ("time as string", edit("step", "t_step", '"20ms"'), "profile.t_step"),
    ("pressure as bool", edit("step", "p_final", "true"), "profile.p_final"),
    ("pressure as table", edit("constant", "p", "{ value = 2 }"), "profile.p"),
    ("pressure bad unit", edit("constant", "p", '"2 atm"'), "profile.p"),
    ("pressure malformed", edit("constant", "p", '"two MPa"'), "profile.p"),
    ("pressure inf", edit("constant", "p", "inf"), "profile.p"),
    ("pressure nan", edit("two_level", "p_low", "nan"), "profile.p_low"),
    ("pressure string inf", edit("two_level", "p_low", '"inf MPa"'), "profile.p_low"),
    ("negative pressure", edit("two_level", "p_high", "-1e6"), "profile.p_high"),
    ("negative pressure string", edit("two_level", "p_high", '"-1MPa"'), "profile.p_high"),
    ("negative time", edit("two_level", "t_high", "-0.01"), "profile.t_high"),
    ("time inf", edit("ramp", "t_start", "inf"), "profile.t_start"),
    ("t_end equal t_start", edit("ramp", "t_end", "0.005"), "profile.t_end"),
    ("t_end before t_start", edit("ramp", "t_end", "0.001"), "profile.t_end"),
    ("table times decrease", edit("table", "times", "[0.0, 0.02, 0.01]"), "profile.times[2]"),
    ("table times repeat", edit("table", "times", "[0.0, 0.01, 0.01]"), "profile.times[2]"),
    ("table times start late", edit("table", "times", "[0.001, 0.01, 0.02]"), "profile.times[0]"),
    ("table negative time", edit("table", "times", "[0.0, -0.01, 0.02]"), "profile.times[1]"),
    ("table lengths", edit("table", "pressures", "[6e6, 3e6]"), "profile.pressures"),
    ("table empty", edit("table", "times", "[]"), "profile.times"),
    ("table not a list", edit("table", "times", "0.0"), "profile.times"),
    ("table bad entry", edit("table", "pressures", '[6e6, "x", 3e6]'), "profile.pressures[1]"),
    ("table negative pressure", edit("table", "pressures", "[6e6, -3e6, 3e6]"), "profile.pressures[1]"),
    ("table slope overflows", edit("table", "times", "[0.0, 5e-324, 0.02]"), "profile.times[1]"),
    *[(f"{kind} {name}", edit(kind, key, value), needle) for kind in ("piecewise_constant", "piecewise_linear")
      for name, key, value, needle in [
          ("times start late", "times", "[0.001, 0.01, 0.02]", "profile.times[0]"),
          ("times repeat", "times", "[0.0, 0.01, 0.01]", "profile.times[2]"),
          ("times decrease", "times", "[0.0, 0.02, 0.01]", "profile.times[2]"),
          ("lengths", "pressures", "[6e6, 3e6]", "profile.pressures"),
          ("empty", "times", "[]", "profile.times"),
          ("not a list", "pressures", "6e6", "profile.pressures"),
          ("negative pressure", "pressures", "[6e6, -3e6, 3e6]", "profile.pressures[1]"),
          ("bad unit", "pressures", '[6e6, "3 atm", 3e6]', "profile.pressures[1]"),
          ("time inf", "times", "[0.0, 0.01, inf]", "profile.times[2]"),
          ("missing pressures", "pressures", None, "profile.pressures"),
          ("unknown key", "p", "2e6", "profile.p"),
      ]],
    ("piecewise_linear slope overflows", edit("piecewise_linear", "times", "[0.0, 5e-324, 0.02]"),
     "profile.times[1]"),
    ("profile not a table", 'profile = 3\n', "[profile]"),
    ("missing profile table", '[optimizer]\nx = 1\n', "[optimizer]"),
    ("empty file", "", "[profile]"),
    ("invalid TOML", '[profile]\nkind = "step\n', "invalid TOML"),
    ("invalid TOML duplicate", '[profile]\nkind = "constant"\np = 1\np = 2\n', "invalid TOML"),
]


def assert_one_line(exc, *needles):
    msg = str(exc.value)
    assert "\n" not in msg and msg.strip() == msg and msg
    for needle in needles:
        assert needle in msg, (needle, msg)


@pytest.mark.parametrize("text, field", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_file(tmp_path, text, field):
    path = tmp_path / "bad_profile.toml"
    path.write_text(text)
    with pytest.raises(InputError) as exc:
        load_profile(path)
    assert_one_line(exc, field, str(path))


def test_every_kind_is_good():
    for kind in GOOD:
        assert P.from_dict(tomllib.loads("[profile]\n" + GOOD[kind])["profile"]).kind == kind


def test_unreadable_files(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(InputError) as exc:
        load_profile(missing)
    assert_one_line(exc, str(missing), "cannot read")
    with pytest.raises(InputError) as exc:
        load_profile(tmp_path)  # a directory
    assert_one_line(exc, str(tmp_path))
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00[profile]")
    with pytest.raises(InputError) as exc:
        load_profile(binary)
    assert_one_line(exc, str(binary), "UTF-8")


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: P.constant(-1.0), "profile.p"),
        (lambda: P.constant(float("nan")), "profile.p"),
        (lambda: P.constant(None), "profile.p"),
        (lambda: P.step(1e6, 2e6, float("inf")), "profile.t_step"),
        (lambda: P.ramp(1e6, 2e6, 0.02, 0.01), "profile.t_end"),
        (lambda: P.two_level(1e6, -0.1, 2e6), "profile.t_high"),
        (lambda: P.table([0.0, 0.01], [1e6]), "profile.pressures"),
        (lambda: P.table("0 0.01", [1e6, 2e6]), "profile.times"),
        (lambda: P.table(np.array([0.0, 0.0]), np.array([1e6, 2e6])), "profile.times[1]"),
        (lambda: P.from_dict([1, 2]), "[profile]"),
        (lambda: P.piecewise_constant([0.0, 0.01], [1e6]), "profile.pressures"),
        (lambda: P.piecewise_linear([0.0, 0.0], [1e6, 2e6]), "profile.times[1]"),
        (lambda: P.piecewise_linear([0.01], [1e6]), "profile.times[0]"),
    ],
)
def test_bad_in_memory(build, field):
    with pytest.raises(InputError) as exc:
        build()
    assert_one_line(exc, field, "<memory>")


def test_constructors_coerce():
    assert P.constant("2 MPa") == P.constant(2e6) == P.from_pressure(2_000_000)
    tb = P.table(np.array([0, 0.01]), (np.int64(1_000_000), "3MPa"))
    assert tb.times == (0.0, 0.01) and tb.pressures == (1e6, 3e6)
    assert all(type(x) is float for x in tb.times + tb.pressures)
    assert P.constant(2e6) == P.Constant(2e6, source="elsewhere")  # source is not compared
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.constant(2e6).p = 3e6


# ----------------------------------------------------------------------------- parse_pressure


@pytest.mark.parametrize(
    "text, pa",
    [
        ("2MPa", 2e6),
        ("2 MPa", 2e6),
        ("2mpa", 2e6),
        ("2 MPA", 2e6),
        ("  2.5 MPa ", 2.5e6),
        ("20bar", 2e6),
        ("20 BAR", 2e6),
        ("2e6Pa", 2e6),
        ("2E6 pa", 2e6),
        ("1500kPa", 1.5e6),
        ("1500 KPA", 1.5e6),
        ("2e6", 2e6),
        ("2000000", 2e6),
        (".5MPa", 5e5),
        ("5.MPa", 5e6),
        ("0.1MPa", 1e5),
        ("2.2 MPa", 2.2e6),
        ("+3MPa", 3e6),
        ("0", 0.0),
        ("0 MPa", 0.0),
        ("-0", 0.0),
        ("100 psi", 689475.7293168361),
        ("1e-3 MPa", 1000.0),
    ],
)
def test_parse_pressure_accepts(text, pa):
    value = parse_pressure(text)
    assert value == pa and type(value) is float
    assert math.copysign(1.0, value) == 1.0


@pytest.mark.parametrize(
    "text",
    ["", "   ", "MPa", "two MPa", "2 M Pa", "2MPa2", "2,5MPa", "1e", "2 atm", "2 Mpascal", "2 m", "2Pa/s",
     "-2MPa", "-1e-9", "inf", "-inf", "nan", "inf MPa", "1e400", "1e306 MPa", "2\nMPa", "2 MPa; rm -rf"],
)
def test_parse_pressure_rejects(text):
    with pytest.raises(InputError) as exc:
        parse_pressure(text, option="--pressure")
    assert_one_line(exc, "--pressure", repr(text))


def test_parse_pressure_messages():
    with pytest.raises(InputError, match=r"^--p-max: unknown pressure unit 'atm' in '2 atm'"):
        parse_pressure("2 atm", option="--p-max")
    with pytest.raises(InputError, match="is negative"):
        parse_pressure("-2MPa")
    with pytest.raises(InputError, match="not finite"):
        parse_pressure("1e400")
    with pytest.raises(InputError, match="cannot read pressure"):
        parse_pressure("abc")
    with pytest.raises(InputError, match="^--pressure: a pressure must be"):
        parse_pressure(None)
    assert parse_pressure(2e6) == 2e6
    with pytest.raises(InputError):
        parse_pressure(True)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 1e9, allow_nan=False), st.sampled_from(sorted(P.PRESSURE_UNITS)), st.booleans())
def test_parse_pressure_round_trip(x, unit, space):
    text = f"{x!r}{' ' if space else ''}{unit}"
    factor = float(P.PRESSURE_UNITS[unit])
    assert parse_pressure(text) == pytest.approx(x * factor, rel=1e-15)
    assert parse_pressure(text.upper()) == parse_pressure(text)


# ----------------------------------------------------------------------------- check_limit


def test_check_limit():
    check_limit(P.constant(10e6), 10e6, "x")  # equal is fine
    check_limit(P.two_level(8e6, 0.01, 2e6), 8e6, "x")
    with pytest.raises(InputError) as exc:
        check_limit(P.two_level(12e6, 0.01, 2e6), 10e6, "controllers/boost.toml")
    assert_one_line(exc, "controllers/boost.toml", "profile.p_high", "12 MPa", "p_max = 10 MPa")
    with pytest.raises(InputError) as exc:
        check_limit(P.table([0, 0.01, 0.02], [1e6, 11e6, 12.5e6]), 10e6, "--profile")
    assert_one_line(exc, "--profile", "profile.pressures[2]", "12.5 MPa", "20 ms", "p_max = 10 MPa")
    with pytest.raises(InputError) as exc:
        check_limit(P.piecewise_constant([0, 0.01, 0.02], [1e6, 13e6, 13e6]), 12e6, "opt.toml")
    assert_one_line(exc, "opt.toml", "profile.pressures[1]", "13 MPa", "10 ms", "p_max = 12 MPa")
    with pytest.raises(InputError) as exc:  # close to the limit: enough digits to tell them apart
        check_limit(P.constant(10e6 + 1.0), 10e6, "s")
    assert_one_line(exc, "10.000001 MPa", "p_max = 10 MPa")
    with pytest.raises(InputError) as exc:  # the source defaults to the profile's
        check_limit(P.step(1e6, 5e6, 0.01, source="f.toml"), 4e6)
    assert_one_line(exc, "f.toml", "profile.p_final", "p_max = 4 MPa")
    for bad in (float("nan"), -1.0, "10MPa"):
        with pytest.raises(InputError) as exc:
            check_limit(P.constant(1e6), bad, "opt")
        assert_one_line(exc, "opt", "p_max")


@FAST
@given(profiles, st.floats(0.0, 20e6))
def test_check_limit_matches_max_pressure(profile, p_max):
    if profile.max_pressure() <= p_max:
        check_limit(profile, p_max, "s")
        assert np.all(profile.value(probe_times(profile, np.random.default_rng(1))) <= p_max * (1 + 1e-12))
    else:
        with pytest.raises(InputError):
            check_limit(profile, p_max, "s")


def test_scaled_multiplies_every_pressure_and_keeps_the_times():
    t = P.table([0.0, 0.01, 0.02], ["1MPa", "3MPa", "2MPa"])
    s = t.scaled(1.5)
    ts = np.array([0.0, 0.005, 0.01, 0.015, 0.03])
    assert np.allclose(s.value(ts), 1.5 * t.value(ts), rtol=1e-15)
    assert s.breakpoints() == t.breakpoints()
    assert P.constant("2MPa").scaled(1 + 1e-9).max_pressure() == 2e6 * (1 + 1e-9)
    with pytest.raises(InputError, match="scale"):
        t.scaled(0.0)


@given(profiles, st.integers(0, 15))
def test_a_scaled_profile_has_the_same_segments(profile, k):
    """An ensemble member (pressure x (1 + k 1e-5)) runs on its nominal's simulator: collinear knots stay merged."""
    s = profile.scaled(1 + k * 1e-5)
    assert s.n_segments == profile.n_segments and s.breakpoints() == profile.breakpoints()


def test_a_rate_limited_collinear_table_keeps_its_segments_when_scaled():
    # three knots on one 500 MPa/s line, where the rounding of the knot slopes once split the line for some scales
    t = P.table([0.0, 3e-3, 6e-3, 9e-3], [1e6, 2.5e6, 4e6, 4e6])
    assert t.n_segments == 2 and t.breakpoints() == [6e-3]
    assert {t.scaled(1 + k * 1e-5).n_segments for k in range(16)} == {2}
