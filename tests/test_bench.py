"""Smoke test of the benchmark machinery (speed itself is measured by the benchmark, not by tests)."""

import math

import pytest

from dctctrl import bench, params


def test_refined_propshaft_keeps_total_inertia_and_compliance():
    p = params.reference()
    q = bench.refine_propshaft(p, 16)
    assert q.propshaft.elements == 16
    assert math.isclose(16 * q.propshaft.J_element, 4 * p.propshaft.J_element)
    assert math.isclose(17 / q.propshaft.k_element, 5 / p.propshaft.k_element)


@pytest.mark.slow
def test_quick_benchmark_with_a_full_run_reports_every_field(monkeypatch):
    """One quick benchmark run (each takes about a minute): every field of the summary, the full-run path of
    the paper's method with a fast stand-in for it so that it fits in a test, and the engaged stage by both
    methods (which the benchmark includes)."""
    monkeypatch.setitem(bench.PAPER, "no-backlash", bench.Scipy("LSODA", rtol=1e-6, atol=1e-8))
    monkeypatch.setitem(bench.REFERENCE_RTOL, "no-backlash", 1e-10)
    res = bench.run(params.reference(), quick=True, progress=lambda msg: None, full_paper=True)
    s = res["summary"]
    key = "no-backlash@10MPa"
    for field in ("speedup_vs_paper_method", "speedup_vs_best_scipy", "realtime_factor", "accuracy"):
        assert key in s[field]
    assert s["accuracy"][key]["dctctrl"]["engagement_time_rel"] < 1e-3
    assert math.isfinite(s["dof_exponent"])
    assert {r["method"].split()[0] for r in res["rows"]} >= {"dctctrl", "paper:", "scipy"}
    ours = next(r for r in res["rows"] if r["case"] == key and r["method"].startswith("dctctrl"))
    assert 0 < ours["post_lockup_steps"] < ours["cvodes_steps"] <= ours["rhs_evals"]
    assert ours["us_per_step"] > 0 and ours["linear_solves"] > 0
    lim = s["limit"][key]
    assert lim["steps"] == ours["cvodes_steps"] and lim["target_rt"] == 10
    # the limit is the step count at the measured cost: the integrator alone is never slower than the run
    assert lim["integrator_only_s"] <= ours["wall_s"] and lim["rt_limit"] >= s["realtime_factor"][key]
    assert any(r["method"].startswith("limit:") for r in res["rows"] if r["case"] == key)
    # over its timed window the paper's max-step-bound RK45 is accurate, and so are we
    win = s["accuracy_paper_window"][key]
    assert 0 < win["paper_window_state_rel"] < 1e-6 and 0 < win["dctctrl_window_state_rel"] < 1e-6
    assert s["reuse"]["build_s"] > 0 and len(s["reuse"]["run_s"]) == 3
    # the full run: LSODA at rtol 1e-6 is less accurate than our loosest level, so that level is the comparison
    eq = s["paper_equal_accuracy"][key]
    assert s["paper_method_basis"][key].startswith("measured full run")
    assert eq["dctctrl"]["rtol"] == bench.LADDER[0] and bench._as_accurate(eq["dctctrl"]["accuracy"], eq["paper"])
    assert s["speedup_vs_paper_method"][key] > 0
    assert any(r["method"].endswith("(full run)") for r in res["rows"])
    # the engaged stage, exact against CVODES
    engaged = s["engaged_stage"]
    rows = {(r["case"], r["method"]): r for r in engaged["rows"]}
    for case in ("no-backlash@10MPa", "backlash-damped@10MPa"):
        cv, ex = rows[(case, "engaged cvodes")], rows[(case, "engaged exact")]
        for r in (cv, ex):
            assert r["pre_lockup_wall_s"] > 0 and r["engaged_wall_s"] > 0 and r["realtime_factor"] > 0
        assert ex["engaged_speedup"] == cv["engaged_wall_s"] / ex["engaged_wall_s"]
        assert engaged["equality"]["single_run"][case]["engagement_time_rel"] == 0.0
    assert rows[("backlash-damped@10MPa", "engaged exact")]["events"] > 0
    assert rows[("backlash-damped@10MPa", "engaged exact-python")]["events"] > 0
    # the grid loop in C is the Python one's algorithm: without backlash the same run to rounding
    assert abs(engaged["equality"]["single_run"]["no-backlash@10MPa@python-loop"]["clonk_rel"]) < 1e-9
    assert abs(engaged["equality"]["single_run"]["no-backlash@10MPa@rtol1e-10"]["clonk_rel"]) < 1e-5
    # the CVODES configurations: the energy quadratures as states save CasADi's quadrature call of every step
    setup = s["cvodes_setup"]
    rows = {(r["case"], r["method"]): r for r in setup["rows"]}
    first = next(iter(bench.CVODES_SETUPS))
    before, now = f"CVODES, {first}", f"CVODES, {bench.DEFAULT_SETUP}"
    for case in ("no-backlash@10MPa", "backlash-damped@10MPa"):
        assert rows[(case, now)]["calls_per_step"] < rows[(case, before)]["calls_per_step"] - 0.9
        assert rows[(case, before)]["speedup"] == 1.0 and rows[(case, now)]["realtime_factor"] > 0
    pairs = [(first, bench.DEFAULT_SETUP)] + ([(bench.DEFAULT_SETUP, bench.SUNDIALS_SETUP)]
                                              if setup["sundials"] is None else [])
    assert sorted(setup["equality"]) == sorted(f"{b} against {a}" for a, b in pairs)
    for eq in setup["equality"].values():
        tight = eq["single_run"]["no-backlash@10MPa@rtol1e-10"]
        assert abs(tight["clonk_rel"]) < 1e-5 and abs(tight["engagement_time_rel"]) < 1e-6


def test_limit_is_steps_times_cost_per_step():
    fig = {"cvodes_steps": 1000, "us_per_step": 10.0, "post_lockup_steps": 400, "post_lockup_us_per_step": 5.0}
    lim = bench.limit(fig, sim_time=0.1, window=0.05, target=10.0)
    assert math.isclose(lim["integrator_only_s"], 0.01)
    assert math.isclose(lim["rt_limit"], 10.0) and math.isclose(lim["rt_limit_window"], 25.0)
    assert math.isclose(lim["us_per_step_for_target"], 10.0)


@pytest.mark.slow
def test_equal_accuracy_finds_the_loosest_tolerance_as_accurate_as_a_target():
    p = params.reference()
    opts = bench.Options()
    ref, _ = bench._timed(p, 10e6, "no-backlash", bench.dc_replace(opts, rtol=1e-11, atol=1e-13))
    tight, _ = bench._timed(p, 10e6, "no-backlash", bench.dc_replace(opts, rtol=3e-10, atol=3e-12))
    target = bench._accuracy(tight, ref)
    eq, tried = bench.equal_accuracy(p, 10e6, "no-backlash", opts, target, ref)
    assert eq is not None and eq["rtol"] in bench.LADDER and eq["rtol"] <= 3e-10 and tried[-1] is eq
    assert [e["rtol"] for e in tried] == list(bench.LADDER[:len(tried)])
    assert bench._as_accurate(eq["accuracy"], target)
    loose, _ = bench._timed(p, 10e6, "no-backlash", opts)
    assert not bench._as_accurate(bench._accuracy(loose, ref), target)  # the default is not that accurate


