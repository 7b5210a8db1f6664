"""Energy: with the inputs at zero and the reference losses, energy never rises.

Two routes, independent of each other:

* free responses of both variants integrated by CVODES (tight tolerances) from the
  operating-point speeds, and from rest, with random extra twists: the total energy
  ``kinetic + potential`` (``model.energy``) must never increase between samples, and
  its decrease must equal the integrated dissipation minus input power;
* pointwise at random states (hypothesis): ``d(kinetic + potential)/dt`` along ``f``,
  from a CasADi directional derivative, equals ``input_power - dissipation``, and
  the dissipation is never negative.

The paper's eqs. 5, 9, 12, 17 (damping to ground with a minus sign) and 20-23
(negative bearing stiffness) would fail both.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dctctrl
from dctctrl import linear
from dctctrl.components import Engine
from dctctrl.powertrain import VARIANTS

REL = 1e-9  # round-off level, relative to the total energy (or the gross power flow)


@pytest.fixture(scope="module")
def params():
    return dctctrl.reference()


@pytest.fixture(scope="module")
def models():
    return {v: _model(v)[1] for v in VARIANTS}


# ----------------------------------------------------------------------------- helpers
def zero_input(model) -> np.ndarray:
    u = model.u0()
    assert np.all(u == 0.0) and model.input_names == [s.name for s in model.inputs]
    return u


def level_road(model) -> np.ndarray:
    """Nominal parameters (reference losses) with the road grade set to zero."""
    p = model.p0.copy()
    p[model.p_names.index("vehicle.grade")] = 0.0
    return p


def twist_scale(model) -> np.ndarray:
    """Perturbation scale per coordinate: 5 mrad for rotations, 20 um for bearing DOFs."""
    return np.array([5e-3 if c.kind == "rotational" else 2e-5 for c in model.coordinates])


@functools.lru_cache(maxsize=None)
def _model(variant: str, sync2: str = "engaged"):
    params = dctctrl.reference()
    model = dctctrl.build(params, variant, sync2)
    return params, model


@functools.lru_cache(maxsize=None)
def _op(variant: str):
    params, model = _model(variant)
    return linear.operating_point(model, params)


# ------------------------------------------------------------------------ preconditions
def test_reference_road_is_level(params):
    assert params.vehicle.grade == 0.0


@pytest.mark.parametrize("variant", VARIANTS)
def test_engine_motoring_torque_is_not_positive_at_zero_throttle(params, models, variant):
    """Throttle 0 drags: the map torque is <= 0 at every positive speed, so the engine
    can only take energy out of a free response (input power T*omega <= 0)."""
    model = models[variant]
    engines = [c for c in model.graph.components if isinstance(c, Engine)]
    assert len(engines) == 1
    engine = engines[0]
    speeds = np.linspace(0.0, 1.5 * params.engine.speed_grid_rad_s[-1], 301)[1:]
    torque = [float(engine.map(ca.vertcat(w, 0.0))) for w in speeds]
    assert max(torque) <= 0.0
    # the same through the assembled model: input power at zero input, positive speeds
    op = _op(variant)
    n = len(model.coordinates)
    u = zero_input(model)
    for factor in (0.05, 0.5, 1.0, 2.0, 3.0):
        x = op.x.copy()
        x[n:] *= factor
        assert float(model.energy(x, u, level_road(model))[3]) <= 0.0


# --------------------------------------------------------------------- free responses
def _free_response(model, x0, t_end, n_out=400):
    u = zero_input(model)
    p = level_road(model)
    x = model.x_sym
    kin, pot, diss, pin = model.energy(x, u, p)
    dae = {"x": x, "ode": model.f(x, u, p), "quad": ca.vertcat(diss - pin, pin)}
    opts = dict(abstol=1e-14, reltol=1e-12, linear_multistep_method="adams",
                nonlinear_solver_iteration="functional", max_num_steps=10**6, quad_err_con=True)
    grid = np.linspace(0.0, t_end, n_out + 1)
    F = ca.integrator("free_response", "cvodes", dae, 0.0, grid[1:], opts)
    r = F(x0=x0)
    X = np.hstack([x0[:, None], np.asarray(r["xf"])])
    lost = np.concatenate([[0.0], np.asarray(r["qf"])[0]])
    work_in = np.concatenate([[0.0], np.asarray(r["qf"])[1]])
    E = np.asarray(ca.Function("E", [x], [kin + pot])(X)).ravel()
    V = np.asarray(ca.Function("V", [x], [pot])(X)).ravel()
    return X, E, V, lost, work_in


def _relative_speeds(model, op, rng, scale):
    """Random speeds with the rigid-body (mass-weighted) component removed."""
    n = len(model.coordinates)
    M = np.asarray(model.mass(model.p0)).ravel()
    r = op.x[n:] / np.linalg.norm(op.x[n:])
    qd = rng.normal(size=n) * scale
    return qd - r * (r @ (M * qd)) / (r @ (M * r))


@pytest.mark.parametrize("start", ["operating-point", "rest"])
@pytest.mark.parametrize("variant", VARIANTS)
def test_free_response_energy_never_rises(models, variant, start):
    model = models[variant]
    op = _op(variant)
    n = len(model.coordinates)
    rng = np.random.default_rng(20240 + 7 * VARIANTS.index(variant) + (start == "rest"))
    x0 = op.x.copy()
    x0[:n] += rng.normal(size=n) * twist_scale(model)
    if start == "rest":
        # vibration only: no rigid-body motion, so road load and engine drag are small
        # and a spurious energy source would show against the elastic energy alone
        x0[n:] = _relative_speeds(model, op, rng, 400 * twist_scale(model))
    X, E, V, lost, work_in = _free_response(model, x0, t_end=0.03 if variant == "backlash" else 0.06)

    assert V[0] > 1e-3 * E[0] or start == "operating-point", "the twists must store real elastic energy"
    rises = np.diff(E)
    worst = int(np.argmax(rises))
    assert rises[worst] <= REL * E[worst], (
        f"energy rose by {rises[worst]:.3e} J (of {E[worst]:.6e} J) at sample {worst}")
    assert E[-1] < E[0]
    # the decrease is exactly what was dissipated minus what the sources put in ...
    balance = E + lost - E[0]
    assert np.max(np.abs(balance)) <= 1e-8 * E[0]
    # ... and the sources (engine at zero throttle, level road, T_sync = 0) only take energy out
    assert np.all(np.diff(work_in) <= REL * E[0])
    if start == "operating-point":
        i_e = model.coordinate_of("e")[0]
        assert np.all(X[n + i_e] > 0.0), "engine speed must stay positive (motoring region)"
    if variant == "backlash":
        # the run must exercise the dead zone: every lash opens and closes (rattle)
        G = np.asarray(model.group_potential(X, level_road(model)))
        lashes = [g for g in model.groups if g.endswith(("_mesh", "_teeth"))]
        assert len(lashes) == 4
        for g in lashes:
            is_open = G[model.groups.index(g)] == 0.0
            assert np.count_nonzero(is_open[1:] != is_open[:-1]) >= 2, f"{g} never rattled"


# ------------------------------------------------------------------- pointwise balance
MODELS = [(v, s) for v in VARIANTS for s in ("engaged", "open")]


@functools.lru_cache(maxsize=None)
def _balance_fn(variant: str, sync2: str):
    _, model = _model(variant, sync2)
    x, u, p = model.x_sym, model.u_sym, model.p_sym
    n = len(model.coordinates)
    kin, pot, diss, pin = model.energy(x, u, p)
    xdot = model.f(x, u, p)
    dEdt = ca.jtimes(kin + pot, x, xdot)
    q, qd, qdd = x[:n], x[n:], xdot[n:]
    M = model.mass(p)
    gross = ca.sum1(ca.fabs(M * qd * qdd)) + ca.sum1(ca.fabs(ca.gradient(pot, q) * qd)) + ca.fabs(pin) + ca.fabs(diss)
    return ca.Function("balance", [x, u, p], [dEdt, pin, diss, gross])


def _state(variant, sync2, seed, contact_scale, speed_factor):
    model = _model(variant, sync2)[1]
    n = len(model.coordinates)
    rng = np.random.default_rng(seed)
    op = _op(variant)
    x = np.zeros(model.nx)
    # coordinates of the open-sync model differ by the hub S2: map the op by body names
    ref = _model(variant)[1]
    theta, omega = (np.asarray(v).ravel() for v in ref.body_motion(op.x, ref.p0))
    for i, c in enumerate(model.coordinates):
        b = ref.body_names.index(c.name)
        x[i], x[n + i] = theta[b], omega[b]
    x[:n] += rng.normal(size=n) * twist_scale(model) * contact_scale
    x[n:] = x[n:] * speed_factor + rng.normal(size=n) * 1e4 * twist_scale(model)
    u = np.array([rng.uniform(0, 1) if s.name == "throttle" else rng.normal() * 200.0 for s in model.inputs])
    p = model.p0.copy()
    p[model.p_names.index("vehicle.grade")] = rng.uniform(-0.3, 0.3)  # grade power is an input too
    return model, x, u, p


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    which=st.sampled_from(MODELS),
    seed=st.integers(0, 2**32 - 1),
    contact_scale=st.sampled_from([0.0, 0.3, 1.0, 3.0]),
    speed_factor=st.floats(-2.0, 4.0),
)
def test_power_balance_at_random_states(which, seed, contact_scale, speed_factor):
    model, x, u, p = _state(*which, seed, contact_scale, speed_factor)
    dEdt, pin, diss, gross = (float(v) for v in _balance_fn(*which)(x, u, p))
    assert diss >= 0.0
    assert abs(dEdt - (pin - diss)) <= REL * gross, (
        f"{which}: dE/dt = {dEdt:.12e} but input - dissipation = {pin - diss:.12e} (gross {gross:.3e} W)")


@pytest.mark.parametrize("which", MODELS)
def test_dissipation_is_zero_without_losses_and_motion(which):
    """At rest (all speeds zero) nothing dissipates and the zero input delivers no power."""
    _, model = _model(*which)
    n = len(model.coordinates)
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(size=n) * twist_scale(model), np.zeros(n)])
    kin, pot, diss, pin = (float(v) for v in model.energy(x, model.u0(), model.p0))
    assert kin == 0.0 and diss == 0.0 and pin == 0.0 and pot >= 0.0
