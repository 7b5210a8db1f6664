"""The post-lockup clonk as a Gramian quadratic form, against a simulation and metrics.clonk."""

import numpy as np
import pytest

from dctctrl import gramian, metrics, params, profiles
from dctctrl.simulate import Options, Simulator

OPTS = Options(rtol=1e-8, atol=1e-10)


@pytest.fixture(scope="module", params=[2e6, 10e6], ids=["2MPa", "10MPa"])
def lockup(request):
    """A real no-backlash engagement, the state just after the lock-up transfer and its Gramian."""
    sim = Simulator(params.reference(), profiles.constant(request.param), "no-backlash", OPTS)
    seen = {}
    transfer = sim.transfer

    def spy(source, guard, x, p, u=None):
        x_new, p_new = transfer(source, guard, x, p, u)
        if guard == "gear trapped":
            seen.update(x=x_new, p=p_new, u=u)
        return x_new, p_new

    sim.transfer = spy
    res = sim.run(+1)
    fns = sim.stages["engaged"]
    G = gramian.clonk_gramian(fns.model, seen["p"], seen["x"], seen["u"], res.propshaft, res.rigid_ratios)
    return sim, res, seen, G


def _simulated_clonk(sim, res, seen, x0) -> np.ndarray:
    """The engaged stage from ``x0`` on the simulator's own integrator, then metrics.clonk."""
    fns = sim.stages["engaged"]
    m = fns.model
    pv = np.concatenate([seen["p"], sim.profile.values(), [res.lockup["t_s"]]])
    X, _ = fns.integ.grid(x0, pv, fns.chunk)
    X = np.column_stack([x0, X])
    t = sim.opts.dt_out * np.arange(X.shape[1])
    omega = np.array([np.asarray(m.body_motion(X[:, j], seen["p"])[1]).ravel() for j in range(X.shape[1])])
    idx = [m.body_names.index(b) for b in res.propshaft]
    ratios = [res.rigid_ratios[b] for b in res.propshaft]
    return np.asarray(metrics.clonk(t, omega[:, idx], omega[:, m.body_names.index("T")], ratios, 0.0).elements_rad_s)


def test_gramian_reproduces_the_runs_own_clonk(lockup):
    sim, res, seen, G = lockup
    assert G.clonk_max(seen["x"]) == pytest.approx(res.clonk().max_rad_s, rel=0.01)


def test_gramian_matches_metrics_clonk_from_random_lockup_states(lockup):
    """Speeds perturbed by 2 rad/s and angles by 1 mrad (RMS): every element within 1% (the optimiser's verification asks 10%; the
    quadratic form applies the metric's own filter, measured within 0.05%)."""
    sim, res, seen, G = lockup
    m = sim.stages["engaged"].model
    n = len(m.coordinates)
    rng = np.random.default_rng(7)
    for _ in range(3):
        x0 = seen["x"].copy()
        x0[n:2 * n] += rng.normal(0.0, 2.0, n)
        x0[:n] += rng.normal(0.0, 1e-3, n)
        simulated = _simulated_clonk(sim, res, seen, x0)
        predicted = G.clonk_elements(x0)
        assert np.all(np.abs(predicted / simulated - 1) < 0.01), (predicted, simulated)


def test_gramian_expression_is_the_same_quadratic_form(lockup):
    import casadi as ca

    _, _, seen, G = lockup
    x = ca.MX.sym("x", seen["x"].size)
    f = ca.Function("c2", [x], [ca.vertcat(*G.expr(x))])
    x0 = seen["x"] + 1e-3
    assert np.allclose(np.sqrt(np.asarray(f(x0)).ravel() / G.window), G.clonk_elements(x0), rtol=1e-10)


def _lockup_of(pressure):
    sim = Simulator(params.reference(), profiles.constant(pressure), "no-backlash", OPTS)
    res = sim.run(+1)
    return sim, res, res.transitions[-1]


def test_gramian_with_stage_offsets_predicts_another_lockup():
    """Built at the 2 MPa lock-up, it predicts the 10 MPa run's clonk: the offsets that the lock-up transfer sets
    (where the cone locked, where the gear was trapped) are part of its quadratic form. Without them the
    prediction is off by a factor (measured 4x on a shaped profile)."""
    sim, res2, lock2 = _lockup_of(2e6)
    _, res10, lock10 = _lockup_of(10e6)
    idx = [i for i, n in enumerate(sim.table.p_names) if n.startswith("stage.")]
    m = sim.stages["engaged"].model
    G = gramian.clonk_gramian(m, lock2["p_next"], lock2["x_next"], lock2["u"], res2.propshaft, res2.rigid_ratios,
                              p_index=idx)
    predicted = G.clonk_elements(lock10["x_next"], lock10["p_next"])
    assert np.all(np.abs(predicted / np.asarray(res10.clonk().elements_rad_s) - 1) < 0.01)
    assert G.clonk_max(lock2["x_next"], lock2["p_next"]) == pytest.approx(res2.clonk().max_rad_s, rel=0.01)
