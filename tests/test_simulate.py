"""Engagement simulation: the paper's engagement times, convergence, energy, stick/slip, events."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import casadi as ca

from dctctrl import integrators, params, profiles
from dctctrl.errors import InputError

from dctctrl.powertrain import STAGES
from dctctrl.simulate import Options, Recorder, Simulator

FAST = Options(rtol=1e-7, atol=1e-9)


def run(p, pressure, variant="no-backlash", chamfer=+1, options=FAST):
    return Simulator(p, profiles.constant(pressure), variant, options).run(chamfer)


@pytest.fixture(scope="module")
def ref():
    return params.reference()


def shared_run(simulator, pressure, variant="no-backlash", chamfer=+1, options=FAST):
    """``run`` of the reference model on a shared simulator (the same result, one build)."""
    return simulator(variant, options).run(chamfer, profile=profiles.constant(pressure))


@pytest.fixture(scope="module")
def runs(simulator):
    """No-backlash engagements at 1-5 and 10 MPa."""
    return {mpa: shared_run(simulator, mpa * 1e6) for mpa in (1, 2, 3, 4, 5, 10)}


def test_engagement_times_match_paper_section_4_1(runs):
    t = {mpa: 1e3 * r.engagement_time_s for mpa, r in runs.items()}
    assert 120 <= t[1] <= 160, t
    assert 50 <= t[2] <= 70, t
    assert 15 <= t[10] <= 25, t
    seq = [t[m] for m in (1, 2, 3, 4, 5, 10)]
    assert all(a > b for a, b in zip(seq, seq[1:])), seq


def test_every_stage_transition_fires_in_order(runs, simulator):
    """Every stage but unblocking_slip is visited at constant pressure, first visits in the order of STAGES,
    ending engaged; no gaps."""
    constant_sequence = [s for s in STAGES if s != "unblocking_slip"]
    for r in [*runs.values(), shared_run(simulator, 10e6, chamfer=-1), shared_run(simulator, 10e6, "backlash")]:
        names = [s["name"] for s in r.stages]
        first = sorted(set(names), key=names.index)
        assert first == constant_sequence and names[-1] == "engaged", names
        for a, b in zip(r.stages, r.stages[1:]):
            assert b["start_s"] == a["end_s"]
        assert all(e["to"] == b["name"] for e, b in zip(r.events, r.stages[1:]))


def test_energy_audit_closes_within_one_percent(runs):
    for r in runs.values():
        a = r.audit
        assert a["work_in_j"] > 0
        assert abs(a["residual_j"]) < 0.01 * a["work_in_j"], a


def test_tightening_tolerances_tenfold_converges(ref, runs):
    """10 MPa, no backlash: 1e-7 -> 1e-8 moves engagement time < 0.5% and clonk < 5%."""
    base = runs[10]
    tight = run(ref, 10e6, options=Options(rtol=1e-8, atol=1e-10))
    assert abs(base.engagement_time_s / tight.engagement_time_s - 1) < 0.005
    assert abs(base.clonk().max_rad_s / tight.clonk().max_rad_s - 1) < 0.05


def _locked(r):
    """Samples inside a stage with a locked cone (cone_lock, ring_unblocking), stage edges excluded."""
    sel = np.zeros(r.t.shape, bool)
    for s in r.stages:
        if s["name"] in ("cone_lock", "ring_unblocking"):
            sel |= (r.t > s["start_s"]) & (r.t < s["end_s"])
    return sel


def _static_limit(p, r, sel):
    s = p.synchronizer
    return s.mu_static * r.signals["F_axial"][sel] * s.cone_radius / np.sin(s.cone_angle)


def test_cone_lock_is_exact_stick(ref, runs):
    """While the cone is locked the ring-gear slip is zero to round-off and the torque stays below the limit."""
    for r in (runs[2], runs[10]):
        sel = _locked(r)
        assert sel.sum() > 100
        slip = r.signals["omega_R2"][sel] - r.signals["omega_P2"][sel]
        assert np.max(np.abs(slip)) < 1e-9 * np.max(np.abs(r.signals["omega_P2"]))
        assert np.all(np.abs(r.signals["T_cone"][sel]) <= _static_limit(ref, r, sel) * (1 + 1e-6))


def test_cone_unlocks_only_when_the_static_limit_is_reached(ref, runs):
    """Each 'cone breaks loose' event sits where |T_cone| meets mu_static*F*R/sin(alpha)."""
    seen = 0
    for r in runs.values():
        for e in r.events:
            if e["name"] != "cone breaks loose":
                continue
            seen += 1
            k = np.where(r.t == e["t_s"])[0][0]  # the sample stored at the event, before the transition
            ratio = abs(r.signals["T_cone"][k]) / _static_limit(ref, r, np.array([k]))[0]
            assert ratio == pytest.approx(1.0, abs=1e-4)
    assert seen > 0


def test_first_stage_agrees_with_scipy_radau(ref):
    """The free-fly stage from the initial state: CVODES against scipy's Radau on the same f."""
    sim = Simulator(ref, profiles.constant(2e6), "no-backlash", Options(rtol=1e-10, atol=1e-12, chunk=200))
    st = sim.stages["free_fly_1"]
    x0 = sim.initial_state()
    pp = sim.stage_parameters("free_fly_1")
    p, q = pp[:st.model.p_sym.numel()], pp[st.model.p_sym.numel():]
    t_end = 200 * 1e-5
    xf = st.integ.grid(x0, np.concatenate([pp, [0.0]]), 200)[0][:, -1]
    t = ca.SX.sym("t")
    u = st.u_fn(t, 0.0, q, p)
    f = ca.Function("rhs", [t, st.model.x_sym], [st.model.f(st.model.x_sym, u, p)])
    jac = ca.Function("rhs_jac", [t, st.model.x_sym], [ca.jacobian(f(t, st.model.x_sym), st.model.x_sym)])
    sol = solve_ivp(lambda tt, x: np.asarray(f(tt, x)).ravel(), (0, t_end), x0, method="Radau", rtol=1e-10,
                    atol=1e-12, jac=lambda tt, x: np.asarray(jac(tt, x)))
    assert sol.success
    scale = np.maximum(np.abs(xf), 1e-6 * np.max(np.abs(xf)))
    assert np.max(np.abs(sol.y[:, -1] - xf) / scale) < 1e-5


def test_backlash_carries_more_clonk_than_no_backlash_at_10_mpa(simulator, runs):
    assert shared_run(simulator, 10e6, "backlash").clonk().max_rad_s > runs[10].clonk().max_rad_s


@pytest.mark.parametrize("variant", ["no-backlash", "backlash"])
def test_output_path_matches_the_output_function(simulator, monkeypatch, variant):
    """Every stored chunk of a real 10 MPa run: the vectorised outputs against ``out`` sample by sample."""
    stored = []
    add = Recorder.add

    def spy(self, fns, X, pv, t, t0):
        add(self, fns, X, pv, t, t0)
        stored.append((fns, X, pv.copy(), np.asarray(t, float) - t0, t0, self._y[-1]))

    monkeypatch.setattr(Recorder, "add", spy)
    res = shared_run(simulator, 10e6, variant)
    assert {s[0].name for s in stored} == {s["name"] for s in res.stages}
    for st, X, p, tau, t0, Y in stored:
        assert Y.shape == (len(st.out_names), X.shape[1])
        # first, middle and last column of each chunk; the engaged chunk spans several blocks
        for k in sorted({0, X.shape[1] // 2, X.shape[1] - 1}):
            direct = np.asarray(st.out(X[:, k], p, tau[k], t0)).ravel()
            scale = np.maximum(np.abs(direct), 1e-300)
            assert np.all(np.abs(Y[:, k] - direct) <= 1e-12 * scale), (st.name, k)


def test_outputs_split_into_state_terms_and_casadi(simulator):
    """Body speeds and angles mostly go through numpy; the contact forces and torques through CasADi."""
    sim = simulator("no-backlash", FAST)
    for st in sim.stages.values():
        numpy_side = {st.out_names[i] for i in st._scaled}
        casadi_side = {st.out_names[i] for i in st._nonlinear}
        assert numpy_side | casadi_side == set(st.out_names) and not numpy_side & casadi_side
        assert {"F_axial", "T_cone", "T_dog", "F_piston"} <= casadi_side
        assert {"omega_T", "theta_T", "x_sleeve", "v_sleeve"} <= numpy_side


def test_solver_counters_are_per_run_and_add_up(ref):
    """The same engagement twice on one simulator: identical step counts (the counters restart per run)."""
    sim = Simulator(ref, profiles.constant(10e6), "no-backlash", FAST)
    a, b = sim.run(+1).solver_stats, sim.run(+1).solver_stats
    for key in ("calls", "steps", "rhs_evals", "jac_evals", "lin_setups", "newton_iters", "error_test_fails"):
        assert a["total"][key] == b["total"][key] == sum(s[key] for s in a["stages"].values()), key
    t = a["total"]
    assert t["steps"] > 0 and t["rhs_evals"] >= t["steps"] and 0 < t["jac_evals"] <= t["lin_setups"]
    assert a["stages"]["engaged"]["calls"] == 1 and a["stages"]["engaged"]["steps"] > 0
    assert 0 < t["rhs_wall_s"] + t["jac_wall_s"] + t["quad_wall_s"] < t["wall_s"]


@pytest.mark.skipif(integrators.compiler() is None, reason="no C compiler")
@pytest.mark.slow
def test_compiled_stage_functions_give_the_same_engagement(ref, tmp_path, monkeypatch):
    """Options(compiled=True) on CasADi's CVODES: the same samples, to the bit, and the same step counts, from a
    fresh cache."""
    monkeypatch.setenv("DCTCTRL_CACHE", str(tmp_path))
    a = run(ref, 10e6)
    b = run(ref, 10e6, options=replace(FAST, compiled=True, integrator=integrators.Cvodes()))
    assert list(tmp_path.glob("*.so"))
    assert np.array_equal(a.t, b.t) and a.events == b.events
    for name, y in a.signals.items():
        assert np.array_equal(y, b.signals[name]), name
    assert a.solver_stats["total"]["steps"] == b.solver_stats["total"]["steps"]


def test_compiled_library_is_reused_from_the_cache(tmp_path, monkeypatch):
    if integrators.compiler() is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("DCTCTRL_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    f = ca.Function("twice_sum", [x], [2 * x[0] + x[1]])
    lib = integrators.compiled_library([f])
    stamp = lib.stat().st_mtime_ns
    assert integrators.compiled_library([f]) == lib and lib.stat().st_mtime_ns == stamp
    (g,) = integrators.compiled(f)
    assert float(g(np.array([1.5, 0.25]))) == 3.25


def test_no_compiler_falls_back_to_casadi(monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-dctctrl")
    x = ca.SX.sym("x")
    f = ca.Function("square", [x], [x * x])
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        (g,) = integrators.compiled(f)
    assert g is f


def test_one_simulator_runs_other_profiles_bit_for_bit(ref):
    """The profile's values are parameters: a built simulator runs another profile as a fresh one would."""
    sim = Simulator(ref, profiles.constant(4e6), "no-backlash", FAST)
    for prof in (profiles.constant(10e6), profiles.constant(4e6).scaled(1 + 1e-5)):
        a = sim.run(+1, profile=prof)
        b = Simulator(ref, prof, "no-backlash", FAST).run(+1)
        assert a.profile == prof and a.events == b.events
        assert all(np.array_equal(a.signals[k], b.signals[k]) for k in b.signals)
    ramp = profiles.ramp(1e6, 6e6, 0.002, 0.02)
    with pytest.raises(InputError, match="segment"):
        sim.run(+1, profile=ramp)
    with pytest.raises(InputError, match="p_max"):
        sim.run(+1, profile=profiles.constant(ref.actuator.p_max * 1.01))


def test_a_short_grid_integrates_to_its_last_sample_only():
    """``grid(x, p, nb)`` of CVODES: the exact damped oscillator on ``nb`` samples, at a fraction of the steps
    of the stage's full chunk (it must not integrate the rest of the chunk and drop it)."""
    x, p, t = ca.SX.sym("x", 2), ca.SX.sym("p", 1), ca.SX.sym("t")
    w, zeta = 2 * np.pi * 2000.0, 0.05  # [rad/s], [-]
    ode = integrators.StageODE("osc", x, p, t, ca.vertcat(x[1], -w ** 2 * x[0] - 2 * zeta * w * x[1]),
                               ca.vertcat(x[0] ** 2, 0, 0))
    stage = integrators.Cvodes().build(ode, 1e-5, 1000, 1e-10, 1e-12)
    X_full, _ = stage.grid(np.array([1.0, 0.0]), np.zeros(1), 1000)
    full_steps = stage.stats["steps"]
    stage.reset()
    X, _ = stage.grid(np.array([1.0, 0.0]), np.zeros(1), 50)
    tt = 1e-5 * np.arange(1, 51)
    wd = w * np.sqrt(1 - zeta ** 2)
    exact = np.exp(-zeta * w * tt) * (np.cos(wd * tt) + zeta * w / wd * np.sin(wd * tt))
    assert X.shape == (2, 50)
    assert np.max(np.abs(X[0] - exact)) < 1e-8
    # the same solution within a hundred times rtol, per state relative to its scale (the speed reaches 1e4)
    scale = np.max(np.abs(X_full[:, :50]), axis=1, keepdims=True)
    assert np.max(np.abs(X - X_full[:, :50]) / scale) < 1e-8
    assert stage.stats["steps"] < 0.2 * full_steps


def test_breakpoints_after_lockup_do_not_multiply_the_engaged_stage(ref):
    """A command that ramps down in five segments after lock-up: the engaged stage integrates the window once
    (its steps within 2x of the same command with one segment there), with the same clonk to the tolerance
    (CVODES restarts at every breakpoint: 5e-5 apart at rtol 1e-7)."""
    t_lock = Simulator(ref, profiles.constant(5e6), options=FAST).run(+1).engagement_time_s
    one = profiles.piecewise_linear([0.0, t_lock + 1e-3, t_lock + 0.03], [5e6, 5e6, 1e6])
    knots = np.linspace(t_lock + 1e-3, t_lock + 0.03, 6)
    five = profiles.piecewise_linear([0.0, *knots], [5e6, *np.linspace(5e6, 1e6, 6)])
    assert five.n_segments == one.n_segments + 4
    res = {}
    for name, prof in (("one", one), ("five", five)):
        r = Simulator(ref, prof, options=FAST).run(+1)
        res[name] = (r.solver_stats["stages"]["engaged"]["steps"], r.clonk().max_rad_s)
    assert res["five"][0] < 2 * res["one"][0], res
    assert res["five"][1] == pytest.approx(res["one"][1], rel=1e-3)


def test_a_simulator_on_a_reused_stage_table_runs_as_on_a_fresh_assembly(ref):
    """Simulators share the stage models of one structure and variant (``simulate.stage_table``): one built
    for another parameter set of that structure, after the first, has that set's nominal parameters and runs
    bit for bit as on a freshly assembled table."""
    from dctctrl import simulate, studies
    from dctctrl.stages import StageTable

    damped = params.replace(ref, {**dict(studies.DAMPED_CONTACTS), "synchronizer.mu_dynamic": 0.09})
    prof, opts = profiles.constant(10e6), Options(rtol=1e-6, atol=1e-8, post_lockup=0.01)
    first = Simulator(ref, prof, "backlash", opts)
    reused = Simulator(damped, profiles.constant(3e6), "backlash", opts)
    assert reused.table.stages is first.table.stages and reused.table.params is damped
    assert np.array_equal(reused.table.parameters(), StageTable(damped, "backlash").parameters())
    assert not np.array_equal(reused.table.parameters(), first.table.parameters())
    simulate._TABLES.clear()  # the next build assembles its own stages
    fresh = Simulator(damped, profiles.constant(3e6), "backlash", opts)
    assert fresh.table.stages is not first.table.stages
    a, b = reused.run(+1, profile=prof), fresh.run(+1, profile=prof)
    assert a.engagement_time_s == b.engagement_time_s
    assert np.array_equal(a.signals["omega_P2"], b.signals["omega_P2"])


def test_a_kept_simulator_runs_another_parameter_set_as_its_own_build_would(ref):
    """``studies.simulator`` keeps one build per parameter structure: the damped contacts (other values, the same
    structure) run on the reference's build bit for bit as on a build of their own."""
    from dctctrl import studies

    damped = params.replace(ref, dict(studies.DAMPED_CONTACTS))
    prof, opts = profiles.constant(10e6), Options(rtol=1e-6, atol=1e-8, post_lockup=0.01)
    kept = studies.simulator(ref, prof, "backlash", opts)
    assert studies.simulator(damped, profiles.constant(3e6), "backlash", opts) is kept
    (case,) = studies.run_scaled(damped, prof, "backlash", opts, +1, [1.0], ["damped"])
    own = Simulator(damped, prof, "backlash", opts).run(+1)
    assert case.result.engagement_time_s == own.engagement_time_s
    assert np.array_equal(case.result.signals["omega_P2"], own.signals["omega_P2"])


def test_without_the_systems_sundials_compiled_runs_take_casadis_cvodes(monkeypatch):
    """The SUNDIALS loop is the default only where it builds; elsewhere (a fresh machine with pip alone) compiled
    stage functions run on CasADi's CVODES, and a sweep case's id is the one it always had."""
    from dctctrl import sundials, sweep

    case = sweep.Case("reference", "reference.toml", "sha", "no-backlash", 5e6, "+", compiled=True)
    interpreted = sweep.Case("reference", "reference.toml", "sha", "no-backlash", 5e6, "+")
    monkeypatch.setattr(sundials, "available", lambda: "no SUNDIALS here")
    assert integrators.stage_loop(True) == integrators.stage_loop(False) == "casadi"
    assert isinstance(integrators.default_integrator(True), integrators.Cvodes)
    assert case.case_id == interpreted.case_id
    monkeypatch.setattr(sundials, "available", lambda: None)
    assert integrators.stage_loop(True) == "sundials" and integrators.stage_loop(False) == "casadi"
    assert isinstance(integrators.default_integrator(True), sundials.SundialsCvodes)
    assert case.case_id != interpreted.case_id and case.case_id.startswith("no-backlash+5MPa-")
