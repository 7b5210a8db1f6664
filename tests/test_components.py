"""Component physics on small graphs, against closed-form results.

Each graph is built the way :func:`dctctrl.powertrain.build` builds the real one:
one CasADi symbol per named parameter (:func:`dctctrl.assembly.parameter_symbols`),
components joined at named bodies, one :class:`dctctrl.assembly.Model`.

Sign convention under test (``dctctrl.components``): a rigid mesh maps angles with a
positive ratio, ``theta_gear = ratio * theta_pinion``, so the pinion turns slower by
``1/ratio`` and carries ``ratio`` times the torque.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dctctrl import linear
from dctctrl.assembly import Graph, Model, parameter_symbols
from dctctrl.components import (
    Bearing,
    CompliantGearPair,
    Engine,
    Inertia,
    LashedSynchronizer,
    LockedClutch,
    LossToGround,
    Mass,
    OpenSynchronizer,
    OpenWetClutch,
    RigidGearPair,
    Shaft,
    State,
    TorqueSource,
    VehicleLoad,
)
from dctctrl.components.base import contact_force

TWO_PI = 2 * np.pi


# ----------------------------------------------------------------------------- helpers
def assemble(make, values: dict, name: str = "test") -> Model:
    """Model from ``make(P) -> [components]`` with one symbol per entry of ``values``."""
    p_sym, P = parameter_symbols(values)
    graph = Graph(name).add(*make(P))
    return Model(graph, p_sym, list(values), list(values.values()), "test")


def eigenvalues(model: Model, x=None, p=None) -> np.ndarray:
    x = np.zeros(model.nx) if x is None else x
    A, _ = linear.jacobians(model, x, np.zeros(model.nu), model.p0 if p is None else p)
    return np.linalg.eigvals(A)


#: An undamped rigid-body mode is a defective double zero of A (a Jordan block);
#: round-off splits it by ~sqrt(eps)*|A|, so "zero" means below 1e-6 |A| here.
ZERO = 1e-6


def elastic_frequencies_hz(model: Model, **kw) -> np.ndarray:
    """Damped natural frequencies Im(lambda)/2pi of the oscillatory modes, ascending."""
    lam = eigenvalues(model, **kw)
    scale = np.max(np.abs(lam))
    return np.sort(lam.imag[lam.imag > ZERO * scale]) / TWO_PI


def simulate(model: Model, x0, t_end, u=None, n_out=200):
    u = np.zeros(model.nu) if u is None else u
    dae = {"x": model.x_sym, "ode": model.f(model.x_sym, u, model.p0)}
    # a conservative system drifts by the integration error: Adams at rtol 1e-14 keeps
    # that far below the 1e-9 asked of the model
    opts = dict(abstol=1e-16, reltol=1e-14, linear_multistep_method="adams",
                nonlinear_solver_iteration="functional", max_num_steps=10**7)
    grid = np.linspace(0.0, t_end, n_out + 1)
    F = ca.integrator("F", "cvodes", dae, 0.0, grid[1:], opts)
    return np.hstack([np.asarray(x0, float)[:, None], np.asarray(F(x0=x0)["xf"])])


def total_energy(model: Model, X, u=None):
    u = np.zeros(model.nu) if u is None else u
    kin, pot, _, _ = model.energy(model.x_sym, u, model.p0)
    return np.asarray(ca.Function("E", [model.x_sym], [kin + pot])(X)).ravel()


log_uniform = lambda lo, hi: st.floats(np.log10(lo), np.log10(hi)).map(lambda e: 10.0**e)  # noqa: E731


# ------------------------------------------------------- (a) rigid gear pair: no loss
GEAR_CHAIN = dict(J_A=0.05, k1=2.0e4, c1=0.0, J_G=2.0e-3, J_P=7.0e-3, ratio=2.7, k2=5.0e4, c2=0.0, J_B=0.3)


def gear_chain(P):
    """A --shaft k1-- G => P (rigid, ratio) --shaft k2-- B, with a torque input on A."""
    return [
        Inertia("A", P["J_A"]),
        TorqueSource("drive", "A", "T_in", "input torque on A"),
        Inertia("G", P["J_G"]),
        Shaft("shaft1", "A", "G", P["k1"], P["c1"]),
        Inertia("P", P["J_P"]),
        RigidGearPair("mesh", "G", "P", P["ratio"]),
        Inertia("B", P["J_B"]),
        Shaft("shaft2", "P", "B", P["k2"], P["c2"]),
    ]


def test_rigid_gear_pair_merges_bodies_with_reflected_inertia():
    v = GEAR_CHAIN
    model = assemble(gear_chain, v)
    assert [c.name for c in model.coordinates] == ["A", "G", "B"]
    assert model.coordinates[1].members == pytest.approx({"G": 1.0, "P": 1.0 / v["ratio"]})
    M = np.asarray(model.mass(model.p0)).ravel()
    assert M == pytest.approx([v["J_A"], v["J_G"] + v["J_P"] / v["ratio"] ** 2, v["J_B"]], rel=1e-14)
    # the ratio is a live parameter: the reflected inertia follows it
    p = model.p0.copy()
    p[model.p_names.index("ratio")] = 4.0
    assert float(model.mass(p)[1]) == pytest.approx(v["J_G"] + v["J_P"] / 16.0, rel=1e-14)


def test_rigid_gear_pair_transmits_power_without_loss():
    """Constraint torques recovered from the solved accelerations: the mesh takes
    power c_G*omega_G from the gear and delivers exactly that to the pinion, with the
    torque multiplied by the ratio (c_P = -ratio*c_G)."""
    v = dict(GEAR_CHAIN, c1=3.0, c2=1.5)
    model = assemble(gear_chain, v)
    x, u, p = model.x_sym, model.u_sym, model.p_sym
    n = len(model.coordinates)
    theta, omega = model.body_motion(x, p)
    names = model.body_names
    s = State(dict(zip(names, ca.vertsplit(theta))), dict(zip(names, ca.vertsplit(omega))),
              {sig.name: u[i] for i, sig in enumerate(model.inputs)})
    tau = {b: ca.SX(0) for b in names}
    for comp in model.graph.components:
        for b, load in comp.loads(s).items():
            tau[b] += load
    alpha = ca.mtimes(ca.jacobian(omega, x[n:]), model.xdot_expr[n:])  # body accelerations
    J = model.body_inertia(p)
    constraint = {b: J[i] * alpha[i] - tau[b] for i, b in enumerate(names)}
    fn = ca.Function("mesh", [x, u, p], [constraint["G"], constraint["P"], omega[names.index("G")],
                                         omega[names.index("P")], constraint["A"], constraint["B"]])
    rng = np.random.default_rng(11)
    for _ in range(20):
        xv = np.concatenate([rng.normal(size=n) * 1e-2, rng.normal(size=n) * 100.0])
        cG, cP, wG, wP, cA, cB = (float(val) for val in fn(xv, rng.normal(size=1) * 50.0, model.p0))
        assert abs(cA) < 1e-9 * abs(cG) and abs(cB) < 1e-9 * abs(cG)  # unconstrained bodies
        assert abs(cG * wG) > 1e-3, "test point must carry power through the mesh"
        assert cG * wG + cP * wP == pytest.approx(0.0, abs=1e-10 * abs(cG * wG))
        assert cP == pytest.approx(-v["ratio"] * cG, rel=1e-10)


def test_rigid_gear_chain_without_damping_conserves_energy():
    model = assemble(gear_chain, GEAR_CHAIN)
    rng = np.random.default_rng(5)
    n = len(model.coordinates)
    qd = rng.normal(size=n) * 20.0
    rigid = np.array([1.0, 1.0, 1.0 / GEAR_CHAIN["ratio"]])  # q-speeds of the rigid-body motion
    M = np.asarray(model.mass(model.p0)).ravel()
    qd -= rigid * (rigid @ (M * qd)) / (rigid @ (M * rigid))  # no net drift, bounded angles
    x0 = np.concatenate([rng.normal(size=n) * 1e-2, qd])
    X = simulate(model, x0, t_end=0.2)
    assert np.max(np.abs(X[:n])) < 1.0
    E = total_energy(model, X)
    assert np.max(np.abs(E - E[0])) <= 1e-9 * E[0]
    # it really oscillated: the potential energy went up and down
    _, pot, _, _ = model.energy(model.x_sym, np.zeros(model.nu), model.p0)
    V = np.asarray(ca.Function("V", [model.x_sym], [pot])(X)).ravel()
    assert V.max() - V.min() > 0.1 * E[0]
    # and the power balance holds pointwise with zero dissipation
    _, _, diss, pin = (np.asarray(a).ravel() for a in model.energy(X, np.zeros(model.nu), model.p0))
    assert np.all(diss == 0.0) and np.all(pin == 0.0)


# ------------------------------------------------- (b) two inertias joined by a shaft
@settings(max_examples=30, deadline=None)
@given(J1=log_uniform(1e-4, 10.0), J2=log_uniform(1e-4, 10.0), k=log_uniform(1e2, 1e7))
def test_two_inertia_natural_frequency(J1, J2, k):
    model = assemble(lambda P: [Inertia("1", P["J1"]), Inertia("2", P["J2"]), Shaft("s", "1", "2", P["k"], P["c"])],
                     dict(J1=J1, J2=J2, k=k, c=0.0))
    f = elastic_frequencies_hz(model)
    assert len(f) == 1
    assert f[0] == pytest.approx(np.sqrt(k * (1 / J1 + 1 / J2)) / TWO_PI, rel=1e-9)
    lam = eigenvalues(model)
    assert np.sum(np.abs(lam) < ZERO * np.max(np.abs(lam))) == 2  # rigid body: angle and speed


def test_elastic_indices_ignore_an_undamped_rigid_body_mode():
    """Round-off splits the undamped rigid-body double zero into +-sqrt(eps)|A|:
    that pair is not an elastic mode (regression: a 1e-9 threshold counted it)."""
    for k in np.logspace(2, 7, 31):
        model = assemble(lambda P: [Inertia("1", P["J1"]), Inertia("2", P["J2"]),
                                    Shaft("s", "1", "2", P["k"], P["c"])], dict(J1=1.0, J2=10.0, k=k, c=0.0))
        lam = eigenvalues(model)
        assert len(linear.elastic_indices(lam)) == 1, f"k = {k:g}: eigenvalues {lam}"


@pytest.mark.parametrize("zeta", [0.01, 0.1, 0.5])
def test_two_inertia_damping_ratio(zeta):
    """Relative twist obeys J_eff*phi'' + c*phi' + k*phi = 0 with J_eff = J1 J2/(J1+J2)."""
    J1, J2, k = 0.2, 0.05, 3.0e4
    J_eff = J1 * J2 / (J1 + J2)
    c = 2 * zeta * np.sqrt(k * J_eff)
    model = assemble(lambda P: [Inertia("1", P["J1"]), Inertia("2", P["J2"]), Shaft("s", "1", "2", P["k"], P["c"])],
                     dict(J1=J1, J2=J2, k=k, c=c))
    lam = eigenvalues(model)
    osc = lam[lam.imag > ZERO * np.max(np.abs(lam))]
    assert len(osc) == 1
    assert abs(osc[0]) == pytest.approx(np.sqrt(k / J_eff), rel=1e-9)
    assert -osc[0].real / abs(osc[0]) == pytest.approx(zeta, rel=1e-9)


# ---------------------------------------------- (c) two inertias through a gear reduction
def reduced(P, pinion_first=False):
    """J1 --shaft k-- G => P (ratio), with J2 rigidly on P."""
    gear_side = [Inertia("J1", P["J1"]), Inertia("G", P["J_G"]), Shaft("shaft", "J1", "G", P["k"], P["c"])]
    pinion_side = [Inertia("P", P["J_P"]), Inertia("J2", P["J2"]), LockedClutch("on_P", "P", "J2")]
    mesh = [RigidGearPair("mesh", "G", "P", P["r"])]
    return pinion_side + gear_side + mesh if pinion_first else gear_side + pinion_side + mesh


@settings(max_examples=30, deadline=None)
@given(J1=log_uniform(1e-3, 1.0), J_G=log_uniform(1e-4, 1e-1), J_P=log_uniform(1e-4, 1e-1),
       J2=log_uniform(1e-3, 10.0), r=log_uniform(0.2, 10.0), k=log_uniform(1e3, 1e6),
       pinion_first=st.booleans())
def test_gear_reduced_two_inertia_frequency(J1, J_G, J_P, J2, r, k, pinion_first):
    """theta_G = r*theta_P: seen from the gear, the pinion side weighs (J_P + J2)/r^2,
    whichever body the assembly picks as the root of the merged coordinate."""
    model = assemble(lambda P: reduced(P, pinion_first), dict(J1=J1, J_G=J_G, J_P=J_P, J2=J2, r=r, k=k, c=0.0))
    assert len(model.coordinates) == 2
    f = elastic_frequencies_hz(model)
    assert len(f) == 1
    expected = np.sqrt(k * (1 / J1 + 1 / (J_G + J_P / r**2 + J2 / r**2))) / TWO_PI
    assert f[0] == pytest.approx(expected, rel=1e-9)


@settings(max_examples=20, deadline=None)
@given(J1=log_uniform(1e-3, 1.0), J_G=log_uniform(1e-4, 1e-1), J_P=log_uniform(1e-4, 1e-1),
       J2=log_uniform(1e-3, 10.0), r=log_uniform(0.2, 10.0), k1=log_uniform(1e3, 1e6), k2=log_uniform(1e3, 1e6))
def test_gear_between_two_shafts_matches_hand_derived_matrices(J1, J_G, J_P, J2, r, k1, k2):
    """J1 --k1-- G => P --k2-- J2. With q = (theta_1, theta_G, theta_2) and
    theta_P = theta_G/r: M = diag(J1, J_G + J_P/r^2, J2); spring 2 twist theta_2 - theta_G/r."""
    def make(P):
        return [Inertia("J1", P["J1"]), Inertia("G", P["J_G"]), Shaft("s1", "J1", "G", P["k1"], 0.0),
                Inertia("P", P["J_P"]), RigidGearPair("mesh", "G", "P", P["r"]),
                Inertia("J2", P["J2"]), Shaft("s2", "P", "J2", P["k2"], 0.0)]
    model = assemble(make, dict(J1=J1, J_G=J_G, J_P=J_P, J2=J2, r=r, k1=k1, k2=k2))
    M = np.diag([J1, J_G + J_P / r**2, J2])
    K = k1 * np.array([[1, -1, 0], [-1, 1, 0], [0, 0, 0]]) + k2 * np.array(
        [[0, 0, 0], [0, 1 / r**2, -1 / r], [0, -1 / r, 1]])
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)[1:]
    assert elastic_frequencies_hz(model) == pytest.approx(np.sqrt(w2) / TWO_PI, rel=1e-8)
    A, _ = linear.jacobians(model, np.zeros(6), np.zeros(0), model.p0)
    assert A[3:, :3] == pytest.approx(-np.linalg.solve(M, K), rel=1e-12, abs=1e-12 * np.abs(A).max())


# -------------------------------------- (d) compliant mesh: stiff and lash-free -> rigid
def compliant(P, bearings=False):
    parts = [Inertia("J1", P["J1"]), Inertia("G", P["J_G"]), Shaft("shaft", "J1", "G", P["k"], 0.0),
             Inertia("P", P["J_P"]), Inertia("J2", P["J2"]), LockedClutch("on_P", "P", "J2")]
    if bearings:
        parts += [Mass("x", P["m_x"]), Mass("y", P["m_y"]), Bearing("bx", "x", P["k_b"], 0.0),
                  Bearing("by", "y", P["k_b"], 0.0)]
    parts.append(CompliantGearPair("mesh", "G", "P", P["r_gear"], P["r"], P["k_mesh"], 0.0, P["lash"],
                                   gear_bearing="x" if bearings else None,
                                   pinion_bearing="y" if bearings else None))
    return parts


REDUCED = dict(J1=0.08, J_G=2.0e-3, J_P=5.0e-3, J2=0.4, r=1.8, k=4.0e4)


def _rigid_frequency(v):
    return np.sqrt(v["k"] * (1 / v["J1"] + 1 / (v["J_G"] + (v["J_P"] + v["J2"]) / v["r"] ** 2))) / TWO_PI


@pytest.mark.parametrize("bearings", [False, True], ids=["pinned", "bearing-dofs"])
def test_stiff_lash_free_compliant_mesh_approaches_rigid_pair(bearings):
    target = _rigid_frequency(REDUCED)
    stiffnesses = (1e7, 1e8, 1e9, 1e10, 1e11, 1e12)
    errors = []
    for stiffness in stiffnesses:
        v = dict(REDUCED, r_gear=0.03, k_mesh=stiffness, lash=0.0, m_x=2.0, m_y=3.0, k_b=10 * stiffness)
        f = elastic_frequencies_hz(assemble(lambda P: compliant(P, bearings), v))
        assert len(f) == (4 if bearings else 2)
        assert f[0] < target  # a compliant mesh only softens the drive line
        errors.append((target - f[0]) / target)
        if stiffness >= 1e9:
            assert f[1] > 20 * f[0]  # the mesh mode moves out of the way
    assert all(b < a for a, b in zip(errors, errors[1:])), errors
    # first-order convergence in 1/k_mesh, to the rigid pair's frequency
    assert errors[-1] * stiffnesses[-1] == pytest.approx(errors[-2] * stiffnesses[-2], rel=0.01)
    assert errors[-1] < 1e-4


def test_compliant_mesh_stiffness_matrix():
    """delta = r_g theta_G - r_p theta_P, r_p = ratio*r_g: torsional stiffness
    k r_g^2 [[1, -ratio], [-ratio, ratio^2]] on (theta_G, theta_P); no force at theta_G = ratio*theta_P."""
    r_g, ratio, k = 0.03, 1.8, 1e8
    model = assemble(lambda P: [Inertia("G", P["J_G"]), Inertia("P", P["J_P"]),
                                CompliantGearPair("mesh", "G", "P", P["r_g"], P["r"], P["k"], 0.0, 0.0)],
                     dict(J_G=2e-3, J_P=5e-3, r_g=r_g, r=ratio, k=k))
    M = np.diag([2e-3, 5e-3])
    A, _ = linear.jacobians(model, np.zeros(4), np.zeros(0), model.p0)
    K = -M @ A[2:, :2]
    assert K == pytest.approx(k * r_g**2 * np.array([[1, -ratio], [-ratio, ratio**2]]), rel=1e-12)
    x = np.array([ratio * 0.7, 0.7, 3.0 * ratio, 3.0])  # meshing kinematics, any angle
    assert np.asarray(model.f(x, np.zeros(0), model.p0)).ravel()[2:] == pytest.approx(0.0, abs=1e-9)


# ------------------------------------------------------------- (e) dead-zone contact law
def _contact(delta, ddelta, k, c, lash):
    return tuple(float(v) for v in contact_force(ca.DM(delta), ca.DM(ddelta), k, c, lash))


contact_params = dict(k=log_uniform(1e3, 1e10), c=st.floats(0.0, 1e4), lash=log_uniform(1e-6, 1e-1))


@settings(max_examples=60, deadline=None)
@given(frac=st.floats(-0.999999, 0.999999), ddelta=st.floats(-1e3, 1e3), **contact_params)
def test_contact_force_is_zero_inside_the_lash(frac, ddelta, k, c, lash):
    assert _contact(frac * lash / 2, ddelta, k, c, lash) == (0.0, 0.0, 0.0)


@settings(max_examples=60, deadline=None)
@given(side=st.sampled_from([-1.0, 1.0]), **contact_params)
def test_contact_force_is_continuous_at_the_lash_boundary(side, k, c, lash):
    """At rest relative to each other, the force and energy are continuous at
    |delta| = lash/2: no jump of k*lash/2 (the paper's eqs. 24-25)."""
    edge = side * lash / 2
    at = _contact(edge, 0.0, k, c, lash)
    assert at[0] == pytest.approx(0.0, abs=1e-12 * k * lash) and at[1] == pytest.approx(0.0, abs=1e-12 * k * lash**2)
    for eps in (1e-3, 1e-6, 1e-9):
        h = eps * lash
        inside, outside = _contact(edge - side * h, 0.0, k, c, lash), _contact(edge + side * h, 0.0, k, c, lash)
        assert inside[0] == 0.0
        assert abs(outside[0] - inside[0]) <= 1.000001 * k * h  # |jump| -> 0 with h
        assert outside[0] == pytest.approx(side * k * h, rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(pen=log_uniform(1e-9, 1e-1), side=st.sampled_from([-1.0, 1.0]), ddelta=st.floats(-1e3, 1e3),
       **contact_params)
def test_contact_force_in_contact(pen, side, ddelta, k, c, lash):
    """Beyond the dead zone: spring k*(delta -+ lash/2), damping c*ddelta while that
    does not make the contact pull, stored energy k*pen^2/2, dissipation >= 0."""
    delta = side * (lash / 2 + pen)
    pen = abs(delta) - lash / 2  # the penetration delta really has (exact subtraction)
    F, V, D = _contact(delta, ddelta, k, c, lash)
    spring = _contact(delta, 0.0, k, c, lash)[0]
    assert spring == pytest.approx(side * k * pen, rel=1e-9)  # acts to reduce delta
    assert V == pytest.approx(0.5 * k * pen**2, rel=1e-9)
    assert D >= 0.0
    plain = k * (delta - side * lash / 2) + c * ddelta
    if side * plain >= 0.0:  # pressing: the plain spring-damper
        assert F == pytest.approx(plain, rel=1e-9, abs=1e-9 * (k * pen + c * abs(ddelta)))
        assert D == pytest.approx(c * ddelta**2, rel=1e-9, abs=1e-12 * (k * pen + c * abs(ddelta)) * abs(ddelta))


@settings(max_examples=60, deadline=None)
@given(pen=log_uniform(1e-9, 1e-1), side=st.sampled_from([-1.0, 1.0]), ddelta=st.floats(-1e3, 1e3),
       **contact_params)
def test_contact_with_lash_never_pulls(pen, side, ddelta, k, c, lash):
    """A separating contact with backlash does not stick (MSL ElastoBacklash): the
    damping is clipped so the force never acts against the penetration."""
    delta = side * (lash / 2 + pen)
    pen = abs(delta) - lash / 2  # the penetration delta really has (exact subtraction)
    F, _, D = _contact(delta, ddelta, k, c, lash)
    assert side * F >= 0.0
    assert F == pytest.approx(side * max(side * (k * pen * side + c * ddelta), 0.0),
                              rel=1e-9, abs=1e-9 * (k * pen + c * abs(ddelta)))
    assert D == pytest.approx((F - side * k * pen) * ddelta, rel=1e-9, abs=1e-9 * (k * pen + c * abs(ddelta)) * abs(ddelta))


def test_contact_potential_is_the_spring_force_integral():
    d, dd, k, c, b = (ca.SX.sym(s) for s in ("d", "dd", "k", "c", "b"))
    F, V, _ = contact_force(d, dd, k, c, b)
    fn = ca.Function("g", [d, dd, k, c, b], [ca.jacobian(V, d), F])
    rng = np.random.default_rng(2)
    for _ in range(200):
        lash = 10 ** rng.uniform(-5, -2)
        delta = rng.uniform(-2, 2) * lash
        dV, Fs = (float(v) for v in fn(delta, 0.0, 1e8, 50.0, lash))
        assert dV == pytest.approx(Fs, rel=1e-12, abs=1e-12)


def test_zero_lash_contact_linearises_as_spring_damper():
    """Lash 0 is "every lash in contact", the premise of linear.operating_point: at
    rest and at any loaded deflection the derivative is (k, c) -- not half of it from
    the tie of a min/max at zero penetration."""
    k, c = 1e8, 300.0
    d, dd = ca.SX.sym("d"), ca.SX.sym("dd")
    F = contact_force(d, dd, k, c, 0.0)[0]
    J = ca.Function("J", [d, dd], [ca.jacobian(F, ca.vertcat(d, dd))])
    for delta in (0.0, 1e-6, -1e-6, 3e-5):
        assert np.asarray(J(delta, 0.0)).ravel() == pytest.approx([k, c], rel=1e-12), delta
        assert _contact(delta, 0.0, k, c, 0.0)[0] == pytest.approx(k * delta, rel=1e-12, abs=1e-300)


def test_zero_lash_contact_is_a_plain_spring_damper():
    """With no backlash both flanks are in contact: nothing can separate, so the law is
    k*delta + c*ddelta for any deflection and rate (MSL ElastoBacklash, b = 0)."""
    k, c = 1e8, 300.0
    rng = np.random.default_rng(8)
    for delta, ddelta in [(0.0, 0.2), (0.0, -0.2), (1e-9, -1.0), (-1e-9, 1.0),
                          *zip(rng.normal(size=30) * 1e-5, rng.normal(size=30) * 10.0)]:
        F, V, D = _contact(delta, ddelta, k, c, 0.0)
        assert F == pytest.approx(k * delta + c * ddelta, rel=1e-12, abs=1e-12), (delta, ddelta)
        assert V == pytest.approx(0.5 * k * delta**2, rel=1e-12, abs=1e-300)
        assert D == pytest.approx(c * ddelta**2, rel=1e-12, abs=1e-300), (delta, ddelta)


# ---------------------------------------------------------------- (f) open wet clutch
@settings(max_examples=100, deadline=None)
@given(w_a=st.floats(-1e3, 1e3), w_b=st.floats(-1e3, 1e3), c=st.floats(0.0, 10.0), T=st.floats(0.0, 50.0),
       w_ref=log_uniform(1e-2, 1e2))
def test_open_wet_clutch_dissipates_for_any_slip(w_a, w_b, c, T, w_ref):
    clutch = OpenWetClutch("c2", "D", "C2", c, T, w_ref)
    s = State({"D": ca.DM(0.3), "C2": ca.DM(-1.2)}, {"D": ca.DM(w_a), "C2": ca.DM(w_b)})
    loads = {b: float(v) for b, v in clutch.loads(s).items()}
    D = float(clutch.dissipation(s))
    assert D >= 0.0
    # the drag drags the hub towards the drum speed, and what it takes from the bodies is heat
    slip = w_a - w_b
    assert loads["C2"] * slip >= 0.0 and loads["D"] == -loads["C2"]
    assert -(loads["D"] * w_a + loads["C2"] * w_b) == pytest.approx(D, rel=1e-9, abs=1e-9)
    assert float(clutch.potential(s)) == 0.0 and float(clutch.input_power(s)) == 0.0


# ------------------------------------------ every component: its energy books balance
MAP_SPEEDS, MAP_THROTTLES = [0.0, 200.0, 600.0], [0.0, 0.5, 1.0]
MAP = [[0.0, 0.0, 0.0], [-15.0, 80.0, 200.0], [-40.0, 30.0, 180.0]]

COMPONENTS = {
    "shaft": lambda: Shaft("s", "a", "b", 3e4, 0.7),
    "loss": lambda: LossToGround("l", "a", 0.02),
    "bearing": lambda: Bearing("br", "a", 2e8, 500.0),
    "mesh-lash-bearings": lambda: CompliantGearPair("m", "a", "b", 0.03, 1.7, 1e8, 200.0, 1e-4, "x", "y"),
    "mesh-pinned": lambda: CompliantGearPair("m", "a", "b", 0.03, 0.6, 1e8, 200.0, 1e-4),
    "sync-teeth": lambda: LashedSynchronizer("t", "a", "b", 9e4, 1.0, 0.01),
    "open-sync": lambda: OpenSynchronizer("o", "a", "b", input_name="T_sync"),
    "wet-clutch": lambda: OpenWetClutch("w", "a", "b", 0.05, 2.0, 5.0),
    "torque-source": lambda: TorqueSource("src", "a", "T_sync", "test torque"),
    "engine": lambda: Engine("eng", "a", MAP_SPEEDS, MAP_THROTTLES, MAP),
    "road-load": lambda: VehicleLoad("road", "a", 1600.0, 0.312, 3.0, 0.4, 0.01, 0.05, 1.2, 0.1),
}


@pytest.mark.parametrize("kind", list(COMPONENTS))
def test_component_energy_books_balance(kind):
    """Power delivered to the bodies = input power - dissipation - d(potential)/dt,
    and the dissipation is never negative."""
    comp = COMPONENTS[kind]()
    bodies = comp.flanges()
    theta = {b: ca.SX.sym(f"th_{b}") for b in bodies}
    omega = {b: ca.SX.sym(f"w_{b}") for b in bodies}
    u = {"throttle": ca.SX.sym("throttle"), "T_e": ca.SX.sym("T_e"), "T_sync": ca.SX.sym("T_sync")}
    s = State(theta, omega, u)
    loads = comp.loads(s)
    assert set(loads) <= set(bodies)
    to_bodies = sum((loads[b] * omega[b] for b in loads), ca.SX(0))
    V = comp.potential(s)
    dVdt = sum((ca.jacobian(V, theta[b]) * omega[b] for b in bodies), ca.SX(0))
    args = [*theta.values(), *omega.values(), *u.values()]
    fn = ca.Function("books", args, [to_bodies, comp.input_power(s), comp.dissipation(s), dVdt, V])
    rng = np.random.default_rng(17)
    for _ in range(300):
        th = [rng.normal() * (3e-4 if b in ("x", "y") else 1e-2) for b in bodies]
        w = [rng.normal() * (0.5 if b in ("x", "y") else 150.0) for b in bodies]
        uv = [rng.uniform(0, 1), rng.normal() * 100, rng.normal() * 100]
        P_b, P_in, D, dV, Vv = (float(v) for v in fn(*th, *w, *uv))
        scale = abs(P_b) + abs(P_in) + abs(D) + abs(dV) + 1e-12
        assert D >= 0.0 and Vv >= 0.0
        assert P_b == pytest.approx(P_in - D - dV, abs=1e-10 * scale)


# ------------------------------------------ uniform chain between heavy ends (propshaft)
@pytest.mark.parametrize("elements", [1, 4, 7])
def test_uniform_chain_between_heavy_ends(elements):
    """N equal inertias J on N+1 equal springs k between two (nearly) fixed ends:
    omega_j = 2 sqrt(k/J) sin(j pi / (2(N+1))), j = 1..N -- for N = 4 the ratios
    sin(j pi/10) of the paper's four propshaft modes."""
    J, k, heavy = 2e-3, 5e5, 1e9

    def make(P):
        names = ["end0", *[f"SH{i + 1}" for i in range(elements)], "end1"]
        parts = [Inertia("end0", heavy * P["J"]), Inertia("end1", heavy * P["J"])]
        parts += [Inertia(b, P["J"]) for b in names[1:-1]]
        parts += [Shaft(f"k{i}", a, b, P["k"], 0.0) for i, (a, b) in enumerate(zip(names, names[1:]))]
        return parts

    f = elastic_frequencies_hz(assemble(make, dict(J=J, k=k)))
    assert len(f) == elements + 1  # the chain modes, plus the two ends against each other
    j = np.arange(1, elements + 1)
    expected = 2 * np.sqrt(k / J) * np.sin(j * np.pi / (2 * (elements + 1))) / TWO_PI
    assert f[1:] == pytest.approx(expected, rel=1e-7)
