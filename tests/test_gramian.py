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
    assert G.clonk_max(seen["x"]) == pytest.approx(res.clonk().max_rad_s, rel=0.10)


def test_gramian_matches_metrics_clonk_from_random_lockup_states(lockup):
    """Speeds perturbed by 2 rad/s and angles by 1 mrad (RMS): every element within 10%."""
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
        assert np.all(np.abs(predicted / simulated - 1) < 0.10), (predicted, simulated)


def test_gramian_expression_is_the_same_quadratic_form(lockup):
    import casadi as ca

    _, _, seen, G = lockup
    x = ca.MX.sym("x", seen["x"].size)
    f = ca.Function("c2", [x], [ca.vertcat(*G.expr(x))])
    x0 = seen["x"] + 1e-3
    assert np.allclose(np.sqrt(np.asarray(f(x0)).ravel() / G.window), G.clonk_elements(x0), rtol=1e-10)
