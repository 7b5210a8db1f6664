"""Linear analysis of the reference powertrain (``dctctrl.linear``), both variants.

Physics: one rigid-body mode (nothing is tied to ground), a stable linear model,
a stiffness matrix that comes from a potential (symmetric, positive semi-definite),
the operating point moving as the rigid gear train dictates. Code: the exact CasADi
linearisation agrees with finite differences of ``model.f`` and with
``control.linearize`` of the nonlinear I/O system; signals are named.

No modal frequency of ``models/reference.toml`` is hard-coded: the set is recalibrated.
"""

from __future__ import annotations

import warnings

import control
import numpy as np
import pytest

import dctctrl
from dctctrl import linear
from dctctrl.powertrain import VARIANTS, propshaft_bodies

#: Elastic modes of the no-backlash model with synchronizer 2 engaged (paper's Table 1).
NO_BACKLASH_ELASTIC_MODES = 13


@pytest.fixture(scope="module")
def params():
    return dctctrl.reference()


@pytest.fixture(scope="module")
def models(params):
    return {v: dctctrl.build(params, v) for v in VARIANTS}


@pytest.fixture(scope="module")
def ops(models, params):
    return {v: linear.operating_point(m, params) for v, m in models.items()}


@pytest.fixture(scope="module")
def modal(models, params, ops):
    return {v: linear.modal_analysis(m, params, ops[v]) for v, m in models.items()}


def _AB(model, op):
    return linear.jacobians(model, op.x, op.u, op.p)


def _split(model, A):
    n = len(model.coordinates)
    M = np.asarray(model.mass(model.p0)).ravel()
    K = -M[:, None] * A[n:, :n]  # generalized stiffness, N m/rad (N/m)
    C = -M[:, None] * A[n:, n:]  # generalized damping
    return M, K, C


def _oscillatory(lam, zero=1e-6):
    """Eigenvalues with Im > zero*max|lambda|, sorted by frequency (an undamped rigid
    double zero would split by ~sqrt(eps)*|A|, hence not 1e-9)."""
    lam = np.asarray(lam)
    osc = lam[lam.imag > zero * np.max(np.abs(lam))]
    return osc[np.argsort(osc.imag)]


# ------------------------------------------------------------------- rigid body, modes
@pytest.mark.parametrize("variant", VARIANTS)
def test_exactly_one_rigid_body_mode(modal, variant):
    assert modal[variant].rigid_body_modes == 1


@pytest.mark.parametrize("variant", VARIANTS)
def test_stiffness_comes_from_a_potential(models, ops, variant):
    """K = -M d(qddot)/dq is symmetric (reciprocity) and positive semi-definite with a
    one-dimensional null space spanned by the rigid-body motion of the gear train."""
    model, op = models[variant], ops[variant]
    A, _ = _AB(model, op)
    M, K, C = _split(model, A)
    scale = np.abs(K).max()
    assert np.abs(K - K.T).max() <= 1e-10 * scale
    ev = np.linalg.eigvalsh(0.5 * (K + K.T))
    assert ev.min() >= -1e-10 * scale
    assert np.sum(ev < 1e-10 * scale) == 1
    n = len(model.coordinates)
    rigid = op.x[n:] / np.linalg.norm(op.x[n:])
    assert np.linalg.norm(K @ rigid) <= 1e-10 * scale
    # the damping couples symmetrically too (dampers, clutch drag, losses, engine slope)
    assert np.abs(C - C.T).max() <= 1e-10 * np.abs(C).max()


def test_open_synchronizer_frees_the_clutch2_branch(params):
    """With synchronizer 2 slipping, clutch 2 + input shaft 2 + gear 2 are held only by
    the open clutch drag and the sync torque input: a second rigid-body mode."""
    model = dctctrl.build(params, "no-backlash", sync2="open")
    assert len(model.coordinates) == 15
    A, _ = linear.jacobians(model, np.zeros(model.nx), model.u0(), model.p0)
    _, K, _ = _split(model, A)
    ev = np.abs(np.linalg.eigvals(K))
    assert np.sum(ev < 1e-10 * ev.max()) == 2


@pytest.mark.parametrize("variant", VARIANTS)
def test_linear_model_is_stable(models, ops, variant):
    A, _ = _AB(models[variant], ops[variant])
    lam = np.linalg.eigvals(A)
    assert lam.real.max() <= 1e-9 * np.abs(lam).max(), f"unstable eigenvalue {lam[np.argmax(lam.real)]}"


@pytest.mark.parametrize("variant", VARIANTS)
def test_elastic_modes_are_damped(modal, variant):
    """Every elastic mode decays (all springs have dampers in parallel or in series)."""
    zetas = [m.damping_ratio for m in modal[variant].modes]
    assert zetas and min(zetas) > 0.0
    high = [(round(m.frequency_hz, 1), round(m.damping_ratio, 4)) for m in modal[variant].modes
            if m.damping_ratio >= 0.10]
    if high:  # the paper: all under 10 %; a calibration matter, reported but not failed
        warnings.warn(f"{variant}: damping ratio >= 10 % in modes {high}", stacklevel=1)


def test_no_backlash_has_thirteen_elastic_modes(models, modal):
    model = models["no-backlash"]
    assert len(model.coordinates) == 14
    assert len(modal["no-backlash"].modes) == NO_BACKLASH_ELASTIC_MODES


@pytest.mark.parametrize("variant", VARIANTS)
def test_every_eigenvalue_is_accounted_for(models, ops, modal, variant):
    """2 per elastic mode + the rigid-body pair + overdamped real eigenvalues = 2n."""
    model, ma = models[variant], modal[variant]
    A, _ = _AB(model, ops[variant])
    lam = np.linalg.eigvals(A)
    n_real = np.sum(np.abs(lam.imag) <= 1e-6 * np.abs(lam).max())
    assert 2 * len(ma.modes) + n_real == model.nx
    f = np.array([m.frequency_hz for m in ma.modes])
    assert np.all(np.diff(f) > 0) and f[0] > 0
    assert f == pytest.approx(_oscillatory(lam).imag / (2 * np.pi), rel=1e-9)


def test_backlash_adds_gear_and_bearing_dofs(models):
    """Per gear pair: gear, pinion and hub S become 3 coordinates (+2), plus bearing x and y (+2)."""
    assert len(models["backlash"].coordinates) == len(models["no-backlash"].coordinates) + 8
    kinds = [c.kind for c in models["backlash"].coordinates]
    assert kinds.count("translational") == 4


# ------------------------------------------------------------------- operating point
@pytest.mark.parametrize("variant", VARIANTS)
def test_operating_point_follows_the_gear_train(models, ops, params, variant):
    model, op = models[variant], ops[variant]
    theta, omega = (np.asarray(v).ravel() for v in model.body_motion(op.x, op.p))
    w = dict(zip(model.body_names, omega))
    v = params.operating_point.vehicle_speed
    fd = params.final_drive
    assert w["T"] == pytest.approx(v, rel=1e-12)
    for b in ("H", "DIFF", "FD3", *propshaft_bodies(params)):
        assert w[b] == pytest.approx(v, rel=1e-9), b
    for b in ("e", "F", "D", "C1", "G1"):
        assert w[b] == pytest.approx(v * fd.ratio_1 * params.gear1.ratio, rel=1e-9), b
    for b in ("C2", "G2"):  # synchronizer 2 engaged: gear 2 also turns with the wheels
        assert w[b] == pytest.approx(v * fd.ratio_2 * params.gear2.ratio, rel=1e-9), b
    assert w["e"] == pytest.approx(params.operating_point.engine_speed, rel=0.02)
    # bearing DOFs do not move in the rigid-body motion
    n = len(model.coordinates)
    for i, c in enumerate(model.coordinates):
        if c.kind == "translational":
            assert abs(op.x[n + i]) <= 1e-12 * v


@pytest.mark.parametrize("variant", VARIANTS)
def test_operating_point_is_quasi_static(models, ops, variant):
    """All bodies accelerate together, at the rate the power balance gives:
    a * v * (r' M r) = input power - dissipation (rigid motion stores no potential)."""
    model, op = models[variant], ops[variant]
    n = len(model.coordinates)
    xdot = np.asarray(model.f(op.x, op.u, op.p)).ravel()
    r = op.x[n:] / op.x[n + model.coordinate_of("T")[0]]
    assert xdot[n:] == pytest.approx(op.acceleration * r, rel=1e-8, abs=1e-8 * np.abs(op.acceleration))
    M = np.asarray(model.mass(op.p)).ravel()
    kin, pot, diss, pin = (float(e) for e in model.energy(op.x, op.u, op.p))
    v = op.x[n + model.coordinate_of("T")[0]]
    assert op.acceleration * v * (r @ (M * r)) == pytest.approx(pin - diss, rel=1e-8, abs=1e-8 * abs(pin))


def test_backlash_is_linearised_with_every_lash_closed(models, ops):
    model, op = models["backlash"], ops["backlash"]
    lash = [i for i, name in enumerate(model.p_names) if name.endswith(".lash")]
    assert lash and np.all(op.p[lash] == 0.0)
    assert any(model.p0[i] > 0 for i in lash)
    others = np.setdiff1d(np.arange(len(model.p0)), lash)
    assert np.array_equal(op.p[others], model.p0[others])


# ---------------------------------------------------------- exact vs finite differences
@pytest.mark.parametrize("variant", VARIANTS)
def test_jacobians_match_central_differences(models, ops, variant):
    model, op = models[variant], ops[variant]
    A, B = _AB(model, op)
    n = len(model.coordinates)

    def f(x, u):
        return np.asarray(model.f(x, u, op.p)).ravel()

    def central(z0, fz, typical):
        cols = []
        for j in range(len(z0)):
            h = 1e-6 * max(abs(z0[j]), typical[j])
            e = np.zeros(len(z0))
            e[j] = h
            cols.append((fz(z0 + e) - fz(z0 - e)) / (2 * h))
        return np.column_stack(cols)

    typical_x = np.concatenate([np.full(n, 1e-2), np.ones(n)])
    A_fd = central(op.x, lambda x: f(x, op.u), typical_x)
    B_fd = central(op.u, lambda u: f(op.x, u), np.ones(model.nu))
    for exact, fd in ((A, A_fd), (B, B_fd)):
        assert np.linalg.norm(fd - exact) <= 1e-5 * np.linalg.norm(exact)
        row = np.abs(exact).max(axis=1, keepdims=True)
        rows = row[:, 0] > 0
        assert np.all(np.abs(fd - exact)[rows] <= 1e-5 * row[rows])
        assert np.all(fd[~rows] == pytest.approx(0.0, abs=1e-9))


# ----------------------------------------------------- control.linearize, named signals
@pytest.mark.parametrize("variant", VARIANTS)
def test_control_linearize_agrees_with_casadi(models, ops, params, variant):
    model, op = models[variant], ops[variant]
    nl = linear.nonlinear_system(model, params)
    by_fd = control.linearize(nl, op.x, op.u, params={"p": op.p})
    exact = linear.linearize(model, params, op)
    for X in ("A", "B", "C"):
        E, F = getattr(exact, X), getattr(by_fd, X)
        assert np.linalg.norm(F - E) <= 1e-6 * np.linalg.norm(E), X
    assert np.abs(by_fd.D).max() == 0.0 and np.abs(exact.D).max() == 0.0
    lam_fd, lam = _oscillatory(np.linalg.eigvals(by_fd.A)), _oscillatory(np.linalg.eigvals(exact.A))
    assert len(lam_fd) == len(lam)
    assert lam_fd.imag == pytest.approx(lam.imag, rel=1e-6)  # frequencies
    assert np.all(np.abs(lam_fd - lam) <= 1e-6 * np.abs(lam))  # and decay rates with them
    # without params the system linearises at the nominal p, which for the backlash model
    # leaves the lashes open: that must NOT be what linear.linearize returns
    if variant == "backlash":
        nominal = control.linearize(nl, op.x, op.u)
        assert np.linalg.norm(nominal.A - exact.A) > 1e-3 * np.linalg.norm(exact.A)


@pytest.mark.parametrize("variant", VARIANTS)
def test_state_space_has_named_signals(models, ops, params, variant):
    model = models[variant]
    sys = linear.linearize(model, params, ops[variant])
    outputs = [f"omega_{b}" for b in propshaft_bodies(params)] + ["omega_T"]
    assert isinstance(sys, control.StateSpace)
    assert sys.state_labels == model.state_names
    assert len(set(sys.state_labels)) == model.nx
    assert sys.input_labels == model.input_names == ["throttle", "T_e", "T_sync"]
    assert sys.output_labels == outputs
    assert all(s.startswith(("theta_", "x_")) for s in sys.state_labels[: model.nx // 2])
    assert all(s.startswith(("omega_", "v_")) for s in sys.state_labels[model.nx // 2:])
    nl = linear.nonlinear_system(model, params)
    assert nl.state_labels == sys.state_labels and nl.input_labels == sys.input_labels
    assert nl.output_labels == sys.output_labels
    # the outputs are the propshaft and wheel speeds: all equal to the wheel speed at the op
    y = sys.C @ ops[variant].x
    assert y == pytest.approx(params.operating_point.vehicle_speed, rel=1e-9)
    # named indexing works as python-control users expect
    sub = sys[outputs[0], "T_sync"]
    assert sub.ninputs == 1 and sub.noutputs == 1
