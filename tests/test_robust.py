"""Robust design: risk measures, command families and the search, against known answers."""

import csv
import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dctctrl import params, profiles
from dctctrl.ocp import families, robust
from dctctrl.errors import InputError
from dctctrl.ocp.risk import RiskMeasure, cvar, quantile


# ----------------------------------------------------------------------------- risk measures


def test_cvar_known_values():
    c = [1.0, 2.0, 3.0, 4.0]
    assert cvar(c, 0.0) == pytest.approx(2.5)
    assert cvar(c, 0.5) == pytest.approx(3.5)
    assert cvar(c, 0.75) == pytest.approx(4.0)
    # a tail of 1.6 scenarios: the worst whole, the next counted 0.6
    assert cvar(c, 0.6) == pytest.approx((4.0 + 0.6 * 3.0) / 1.6)
    assert quantile(c, 0.5) == pytest.approx(2.5)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 10.0), min_size=2, max_size=30), st.floats(0.0, 0.95))
def test_cvar_is_the_rockafellar_uryasev_minimum(values, alpha):
    """CVaR = min over eta of eta + E[(c - eta)+] / (1 - alpha); the minimum lies at one of the values."""
    v = np.asarray(values)
    ru = min(eta + np.mean(np.maximum(v - eta, 0.0)) / (1.0 - alpha) for eta in v)
    assert cvar(v, alpha) == pytest.approx(ru, rel=1e-9, abs=1e-12)
    assert v.mean() - 1e-12 <= cvar(v, alpha) <= v.max() + 1e-12


def test_risk_measure_blends_mean_and_tail():
    c = [1.0, 2.0, 3.0, 4.0]
    assert RiskMeasure(0.75, 0.0)(c) == pytest.approx(2.5)
    assert RiskMeasure(0.75, 1.0)(c) == pytest.approx(4.0)
    assert RiskMeasure(0.5, 0.5)(c) == pytest.approx(0.5 * 2.5 + 0.5 * 3.5)
    for bad in ({"alpha": 1.0}, {"alpha": -0.1}, {"weight": 1.5}, {"weight": math.nan}):
        with pytest.raises(InputError):
            RiskMeasure(**bad)


# ----------------------------------------------------------------------------- the search


def _two_scenarios(thetas, bound_slope=1.0):
    """Clonk of two scenarios 1 + (x - 0.2)^2 + (y - 0.3)^2 and 1 + 4 (x - 0.8)^2 + (y - 0.3)^2; time x."""
    out = []
    for x, y in thetas:
        c = np.array([1 + (x - 0.2) ** 2 + (y - 0.3) ** 2, 1 + 4 * (x - 0.8) ** 2 + (y - 0.3) ** 2])
        out.append((c, np.array([bound_slope * x, bound_slope * x])))
    return out


UNIT_BOX = families.Family("test", ("x", "y"), ("-", "-"), (0.0, 0.0), (1.0, 1.0), 1.0)


@pytest.mark.parametrize("risk, expected_x", [
    (RiskMeasure(0.5, 1.0), 0.6),   # CVaR at 0.5 of two scenarios is their worst: where the two are equal
    (RiskMeasure(0.5, 0.0), 0.68),  # the mean: (0.2 + 4 * 0.8) / 5
])
def test_design_finds_the_known_optimum_of_two_scenarios(risk, expected_x):
    obj = robust.RobustObjective(10.0, 1.0, risk)
    d = robust.design(UNIT_BOX, obj, _two_scenarios, start=[0.5, 0.5], generations=60, sigma0=0.3, seed=3)
    assert d.feasible
    assert d.best.theta[0] == pytest.approx(expected_x, abs=2e-3)
    assert d.best.theta[1] == pytest.approx(0.3, abs=2e-3)
    assert d.best.merit <= d.start.merit


def test_design_holds_the_time_quantile_bound():
    """With the time quantile bounded at 0.5 the worst-case optimum (0.6) is cut to the bound."""
    obj = robust.RobustObjective(0.5, 0.9, RiskMeasure(0.5, 1.0))
    d = robust.design(UNIT_BOX, obj, _two_scenarios, start=[0.3, 0.5], generations=60, sigma0=0.3, seed=3)
    assert d.feasible and d.best.time_quantile_s <= 0.5 * (1 + robust.TIME_RTOL)
    assert d.best.theta[0] == pytest.approx(0.5, abs=3e-3)
    assert d.best.risk == pytest.approx(1 + 4 * 0.3 ** 2, abs=1e-2)


def test_a_time_within_the_integration_paths_agreement_meets_the_bound():
    """The family's constant at 1 MPa on 36 design scenarios measured 2.4e-7 over the constant's own time
    quantile; a start that meets the bound by construction must not lose to a louder one for that."""
    obj = robust.RobustObjective(0.146)
    hair, over = (obj.score(robust.Evaluation(np.zeros(2), np.array([0.2, 0.3]), np.full(2, 0.146 * (1 + e))))
                  for e in (2.4e-7, 1e-3))
    assert obj.feasible(hair) and not obj.feasible(over)
    louder = obj.score(robust.Evaluation(np.zeros(2), np.array([0.4, 0.5]), np.full(2, 0.1)))
    assert robust._better(obj, hair, louder) and robust._better(obj, louder, over)


def test_a_failed_scenario_is_infeasible():
    obj = robust.RobustObjective(1.0)
    ev = obj.score(robust.Evaluation(np.zeros(2), np.array([1.0, np.nan]), np.array([0.1, 0.1])))
    assert ev.failed == 1 and ev.merit == robust.FAILED_MERIT and not obj.feasible(ev)


# ----------------------------------------------------------------------------- families


@pytest.fixture(scope="module")
def reference():
    return params.load(params.MODELS_DIR / "reference.toml")


def _slopes(prof, t_end=0.2):
    t = np.unique(np.concatenate([np.linspace(0, t_end, 4001), np.asarray(prof.breakpoints(), float)]))
    p = np.array([prof.value(x) for x in t])
    return np.diff(p) / np.diff(t)


@pytest.mark.parametrize("kind", ["event", "time"])
def test_family_commands_are_within_the_regulator_limits(kind, reference):
    fam = families.family(kind, reference, 0.043)
    rng = np.random.default_rng(5)
    shapes = set()
    for _ in range(20):
        prof = fam.profile(fam.from_unit(rng.uniform(0, 1, fam.dim)))
        shapes.add(prof.n_segments)
        profiles.check_limit(prof, reference.actuator.p_max)
        if kind == "time":  # the event family's knots are realised in the simulator; see the next test
            assert np.all(np.abs(_slopes(prof)) <= reference.actuator.p_rate_max * (1 + 1e-9))
    assert len(shapes) == 1  # one build runs the whole family


def _realised(prof, starts):
    """The event-scheduled command's pieces ``(start [s], pressure [Pa], slope [Pa/s])`` for segment ``starts``."""
    v = prof.realised_values(starts)
    n = len(v) // 3
    return v[:n], v[n:2 * n], v[2 * n:]


@pytest.mark.parametrize("starts_ms", [(0, 2, 40, 45), (0, 2, 3, 3.5), (0, 1, 1, 1)])
def test_event_family_commands_are_continuous_and_rate_limited_however_the_events_fall(reference, starts_ms):
    """Each segment ramps from the command's value when its event comes, also in the middle of the ramp before
    it (the events 1 ms apart while the ramps take several) or at the same sample."""
    fam = families.EventFamily.of(reference)
    prof = fam.profile(fam.clip([8e6, 2e-3, 10e6, 5.0, 1e6, 0.5, 5e-3, 6e6]))
    rate = reference.actuator.p_rate_max
    S, P, G = _realised(prof, [1e-3 * s for s in starts_ms])
    assert np.all(np.diff(S) >= 0) and np.all(np.abs(G) <= rate * (1 + 1e-9))
    live = [k for k in range(len(S)) if k == len(S) - 1 or S[k + 1] > S[k]]  # pieces of nonzero width
    for j, k in zip(live, live[1:]):  # each ends where the next begins
        assert P[k] == pytest.approx(P[j] + G[j] * (S[k] - S[j]), rel=1e-12), (k, S[k])
    assert (P[live[-1]], G[live[-1]]) == (6e6, 0.0)  # the dog-teeth pressure, reached and held
    assert 0.5 * rate in np.abs(G)  # the release ramp at half the rate limit, from wherever the command was
    assert profiles.from_dict(tomllib.loads(prof.to_toml())["profile"]) == prof  # the rates written and read


@pytest.mark.parametrize("kind", ["event", "time"])
def test_family_constant_is_the_constant(kind, reference):
    fam = families.family(kind, reference, 0.043)
    prof = fam.profile(fam.constant(5e6))
    assert all(prof.value(t) == pytest.approx(5e6) for t in np.linspace(0, 0.1, 50))


def test_bad_family_input(reference):
    with pytest.raises(InputError, match="schedule"):
        families.family("weekly", reference, 0.04)
    with pytest.raises(InputError, match="8 finite parameters"):
        families.EventFamily.of(reference).profile([1.0, 2.0])


# ----------------------------------------------------------------------------- the command


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "dctctrl.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize("args, message", [
    (("--at", "20MPa"), "exceeds the line-pressure limit"),
    (("--at", "fast"), "--at: cannot read pressure 'fast'"),
    (("--first", "10"), "--first 10: the design scenarios must not overlap the verification sample"),
    (("--risk-alpha", "1"), "risk alpha = 1.0 must be in [0, 1)"),
    (("--risk-weight", "2"), "risk weight = 2.0 must be in [0, 1]"),
    (("--time-quantile", "0"), "--time-quantile 0.0 must be in (0, 1]"),
    (("--max-time", "40ms"), "--max-time and --front are the nominal optimiser's"),
    (("--spread", "missing.toml"), "missing.toml: cannot read distribution file"),
    (("--verify-model-variant", "rigid"), "--verify-model-variant 'rigid' is not one of"),
    (("--scenarios", "0"), "argument --scenarios: '0' must be a positive integer"),
])
def test_robust_optimize_bad_input_is_exit_2_with_one_line(tmp_path, monkeypatch, capsys, args, message):
    from dctctrl.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["optimize", "--design", "backlash-damped", *args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_robust_optimize_writes_a_verified_front(tmp_path):
    """A tiny design (2 scenarios, one generation of 2 commands), verified on 2 unseen members."""
    out = tmp_path / "r"
    r = run_cli("optimize", "--design", "backlash-damped", "--at", "5MPa", "--scenarios", "2", "--generations", "1",
                "--popsize", "2", "--verify", "2", "--verify-model-variant", "backlash-damped", "--out", str(out),
                "--json", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert data["kind"] == "robust" and data["scenarios"] == {"n": 2, "first": 64, "seed": 1}
    (point,) = data["front"]
    d = point["design"]
    assert d["evaluations"] == 3 and d["runs"] == 6  # the start and one generation of two, on two scenarios
    assert d["risk_rad_s"] <= d["start_risk_rad_s"]
    v = point["verification"]["backlash-damped"]
    assert v["members_ok"] == 2 and v["mean_ratio"] == pytest.approx(v["clonk_mean_rad_s"] / v["constant_clonk_mean_rad_s"])
    with open(out / "verification" / "spread.csv") as fh:
        rows = [row for row in csv.DictReader(fh) if row["label"] == point["name"]]
    assert sorted(int(row["member"]) for row in rows) == [0, 1]
    assert np.mean([float(row["clonk_max_rad_s"]) for row in rows]) == pytest.approx(v["clonk_mean_rad_s"], rel=1e-12)
    prof = profiles.load_profile(out / point["profile"])
    assert prof.kind == "event_scheduled"
    for name in ("front.csv", "history.csv", "front.png", "report.md"):
        assert (out / name).stat().st_size > 0


# ----------------------------------------------------------------------------- the shipped front

SHIPPED = Path(__file__).resolve().parents[1] / "controllers" / "robust" / "reference"


@pytest.fixture(scope="module")
def shipped():
    from dctctrl import robust_front

    return robust_front.read(SHIPPED / "front.json")


def _runs(label, evaluation):
    with open(SHIPPED / "verification" / "runs.csv") as fh:
        return {int(r["member"]): r for r in csv.DictReader(fh) if r["label"] == label and r["evaluation"] == evaluation}


def test_the_shipped_robust_front_is_current_and_its_figures_are_its_runs(shipped, reference):
    """compare shows it; every reported statistic is that of the shipped per-member runs."""
    from dctctrl import api

    assert api.saved_robust_front(reference) is not None
    assert shipped["scenarios"]["first"] >= shipped["verification_sample"]["n"]  # disjoint samples
    for row in shipped["front"]:
        for ev, f in row["verification"].items():
            runs = _runs(row["name"], ev)
            clonk = [float(r["clonk_max_rad_s"]) for r in runs.values()]
            time_s = [float(r["engagement_time_s"]) for r in runs.values()]
            assert len(runs) == f["members_ok"] == shipped["verification_sample"]["n"]
            assert np.mean(clonk) == pytest.approx(f["clonk_mean_rad_s"], rel=1e-9)
            assert np.quantile(clonk, 0.9) == pytest.approx(f["clonk_p90_rad_s"], rel=1e-9)
            assert np.quantile(time_s, 0.9) == pytest.approx(f["time_p90_s"], rel=1e-9)
            const = [float(r["clonk_max_rad_s"]) for r in _runs(f"constant_{row['at_constant_pa'] / 1e6:g}MPa",
                                                                 ev).values()]
            assert f["mean_ratio"] == pytest.approx(np.mean(clonk) / np.mean(const), rel=1e-9)


@pytest.mark.slow
def test_a_shipped_robust_design_resimulated_from_its_toml_reproduces_its_runs(shipped, reference):
    """The 5 MPa design from its TOML on the first members of the verification sample, without backlash and
    damped: each member's engagement time and clonk as shipped in ``runs.csv``, from which every reported
    figure is computed (checked above). 8 members each: an event-scheduled run stops at every controller
    sample while a segment is pending, and the whole sample takes minutes."""
    from dctctrl import spread

    row = next(r for r in shipped["front"] if r["name"] == "robust_5MPa")
    prof = profiles.load_profile(SHIPPED / row["profile"])
    dist = spread.load(spread.DEFAULT_SPREAD, reference)
    members = dist.sample(shipped["verification_sample"]["n"], shipped["verification_sample"]["seed"])
    for ev, rel in (("no-backlash", 1e-6), ("backlash-damped", 1e-3)):
        from dctctrl.integrators import Cvodes
        from dctctrl.simulate import Options, Simulator

        variant, fixed = spread.MODEL_VARIANTS[ev]
        base = params.replace(reference, dict(fixed)) if fixed else reference
        # the shipped runs were computed with the CVODES engaged stage and the energy quadratures as
        # CVODES quadratures; the defaults (the exact engaged stage, quadratures as states) move a run by
        # CVODES' error at the default tolerances (5e-4 and 8e-5 in clonk without backlash here; more
        # with backlash, where the rattle amplifies it)
        sim = Simulator(base, prof, variant, Options(integrator=Cvodes(quadratures_as_states=False),
                                                     engaged="cvodes"))
        runs = _runs(row["name"], ev)
        clonk, time_s = [], []
        for m in members[:8]:
            r = sim.run(chamfer=m.chamfer, params=dist.member_params(base, m), profile=prof)
            clonk.append(r.clonk().max_rad_s)
            time_s.append(r.engagement_time_s)
            assert clonk[-1] == pytest.approx(float(runs[m.index]["clonk_max_rad_s"]), rel=rel)
            assert time_s[-1] == pytest.approx(float(runs[m.index]["engagement_time_s"]), rel=1e-6)


def test_compare_shows_the_robust_front_first(shipped, reference):
    """Its designs are rows of kind robust, and the report opens with their verification table."""
    from types import SimpleNamespace

    from dctctrl import compare

    found = [compare.OptimalProfile(r["name"], SHIPPED / r["profile"], True, "robust") for r in shipped["front"]]
    plan = compare.make_plan(reference, found, quick=True)
    robust_rows = [e for e in plan.entries if e.kind == "robust"]
    assert [e.name for e in robust_rows] == [r["name"] for r in shipped["front"]]
    text = compare.robust_section(SimpleNamespace(plan=SimpleNamespace(robust_front=shipped)))
    assert text.startswith("## Robust design over the production spread")
    for r in shipped["front"]:
        assert f"| {r['name']} | backlash-damped |" in text
