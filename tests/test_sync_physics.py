"""Synchronizer and actuator physics against closed forms and independent routes.

Each law of ``dctctrl.components`` that the engagement rests on is checked against
a result derived here, not read back from the component:

* :class:`ChamferContact`: the index torque ``F R cot(beta)`` without friction and
  ``F R (1 - sigma mu tan beta)/(tan beta + sigma mu)`` in full sliding (the paper's
  eq. 32, ``sigma = sign(x_dot)``), from a force balance on the face; the loads are
  the gradient of the contact potential (virtual work); friction is tangential to
  the face, of size ``mu F_n``, and never delivers power;
* :class:`ConeClutch`: the squeeze-film rate from the Reynolds equation solved by
  finite differences across the cone strip, and the thinning law
  ``h(t) = h0 / sqrt(1 + 2 K h0^2 t)`` for a constant axial force against scipy's
  integration of the component's rate;
* :func:`orifice_flow`: the turbulent (Bernoulli) limit ``cd A sqrt(2 dp/rho)`` with
  its error bound, the laminar slope at zero, continuity across the transition;
* :class:`Chamber`: ``dp/dt = beta/V (Q - dV/dt)`` (mass balance of a compressible
  oil), ``beta/V Q`` with the piston still, and the chamber's power balance;
* :class:`Detent` and :class:`EndStop`: their force-displacement laws, continuity,
  force = -dV/dx;
* the no-backlash lock-up: the impulse of a real engagement equals
  ``J_eff * delta_omega`` with the reduced inertia of the gear side and the hub
  side, and the common speed after it conserves their momentum.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import simpson, solve_ivp

from dctctrl import metrics, params, profiles
from dctctrl.components import Chamber, ChamferContact, ConeClutch, Detent, EndStop, State
from dctctrl.components.hydraulics import orifice_flow
from dctctrl.powertrain import build
from dctctrl.simulate import Options, Simulator

REF = params.reference()
SY, AC = REF.synchronizer, REF.actuator


def dm_state(theta, omega, u=None, z=None) -> State:
    as_dm = lambda d: {k: ca.DM(float(v)) for k, v in (d or {}).items()}  # noqa: E731
    return State(as_dm(theta), as_dm(omega), as_dm(u), as_dm(z))


def floats(loads: dict) -> dict:
    return {k: float(v) for k, v in loads.items()}


# ----------------------------------------------------------------------------- chamfer contact

def chamfer(mu=SY.mu_chamfer, side=+1.0, beta=SY.chamfer_angle, c=0.0):
    """The ring chamfer of the reference: sleeve on part R2, the sleeve turning with hub S2."""
    return ChamferContact("ch", "sleeve", "R2", "S2", SY.index_radius, beta, mu, SY.chamfer_k, c,
                          SY.sliding_speed_ref, SY.ring_gap, 0.0, side)


def indexing_state(v, side, beta=SY.chamfer_angle, pen=1e-5):
    """The sleeve pressed ``pen`` [m] into the face, sliding along it at axial speed ``v`` [m/s].

    The part turns so that the contact neither closes nor opens (d(d)/dt = 0): on the
    face ``x - x_face + side*u*cot(beta) = 0`` that is ``du/dt = -side*v*tan(beta)``.
    """
    R = SY.index_radius
    du = -side * v * np.tan(beta)
    return dm_state({"sleeve": SY.ring_gap + pen, "R2": 0.31, "S2": 0.31}, {"sleeve": v, "R2": 50.0 + du / R,
                                                                           "S2": 50.0})


def index_torque_closed_form(side, sigma, mu, beta):
    """Torque on the hub over F*R from a force balance on the face (the paper's eq. 32, sign made physical).

    The face normal is n = (sin beta, side cos beta) in (x, u); the sleeve pushes the
    part with F_n along n and, while sliding, with mu*F_n along the face against the
    sliding. Axial part F = F_n (sin beta + sigma mu cos beta); tangential part on the
    part -side F_n (cos beta - sigma mu sin beta), reacted on the hub.
    """
    return side * (1 - sigma * mu * np.tan(beta)) / (np.tan(beta) + sigma * mu)


@pytest.mark.parametrize("side", [+1.0, -1.0])
@pytest.mark.parametrize("v", [0.05, -0.05, 0.0])
def test_chamfer_index_torque_without_friction_is_f_r_cot_beta(side, v):
    comp = chamfer(mu=0.0, side=side)
    s = indexing_state(v, side)
    F = float(comp.axial_force(s))
    loads = floats(comp.loads(s))
    assert F > 0 and loads["sleeve"] == pytest.approx(-F, rel=1e-14)  # it pushes the sleeve back
    assert loads["S2"] == pytest.approx(-loads["R2"], rel=1e-14)  # the torque on the part is reacted on the hub
    assert loads["S2"] / (F * SY.index_radius) == pytest.approx(side / np.tan(SY.chamfer_angle), rel=1e-12)


@pytest.mark.parametrize("side", [+1.0, -1.0])
@pytest.mark.parametrize("v, sigma", [(0.05, +1), (-0.05, -1)], ids=["sleeve advancing", "sleeve backing off"])
@pytest.mark.parametrize("beta, mu", [(SY.chamfer_angle, SY.mu_chamfer), (0.9, 0.25), (1.3, 0.05)])
def test_chamfer_index_torque_with_sliding_friction(side, v, sigma, beta, mu):
    """Full sliding (|slide| = 1e3 v_ref): sleeve advancing gives F R (1 - mu tan b)/(mu + tan b)."""
    comp = chamfer(mu=mu, side=side, beta=beta)
    s = indexing_state(v, side, beta)
    F = float(comp.axial_force(s))
    T_hub = float(comp.loads(s)["S2"])
    expected = index_torque_closed_form(side, sigma, mu, beta)
    assert T_hub / (F * SY.index_radius) == pytest.approx(expected, rel=1e-12)
    if sigma > 0:
        assert abs(T_hub) < F * SY.index_radius / np.tan(beta)  # friction opposes the indexing
    else:
        assert abs(T_hub) > F * SY.index_radius / np.tan(beta)  # and helps when the sleeve is pushed back


def test_chamfer_friction_vanishes_at_rest():
    """Regularised friction: held still (blocking), the index torque is the frictionless F R cot(beta)."""
    comp, s = chamfer(mu=0.3), indexing_state(0.0, +1.0)
    assert float(comp.loads(s)["S2"]) / (float(comp.axial_force(s)) * SY.index_radius) == pytest.approx(
        1 / np.tan(SY.chamfer_angle), rel=1e-12)


@pytest.mark.parametrize("side", [+1.0, -1.0])
def test_chamfer_loads_are_virtual_work_of_the_contact(side):
    """Spring part: loads = -grad(potential) in (x, theta_part, theta_hub). Friction part (the loads with
    mu = 0.2 less those with mu = 0): tangential to the face, at most mu F_n, never delivering power.
    And the books close: power to the bodies = -dV/dt - D, D >= 0."""
    bodies = ["sleeve", "R2", "S2"]
    theta = {b: ca.SX.sym(f"th_{b}") for b in bodies}
    omega = {b: ca.SX.sym(f"w_{b}") for b in bodies}
    s = State(theta, omega)
    q, w = ca.vertcat(*theta.values()), ca.vertcat(*omega.values())
    smooth, rough = chamfer(mu=0.0, side=side, c=300.0), chamfer(mu=0.2, side=side, c=300.0)
    L0 = ca.vertcat(*[smooth.loads(s)[b] for b in bodies])
    L1 = ca.vertcat(*[rough.loads(s)[b] for b in bodies])
    power = ca.dot(L1, w) + ca.dot(ca.jacobian(rough.potential(s), q).T, w) + rough.dissipation(s)
    fn = ca.Function("f", [q, w], [L0, L1, -ca.jacobian(smooth.potential(s), q).T, power,
                                   rough.dissipation(s)])
    R, beta = SY.index_radius, SY.chamfer_angle
    n = np.array([np.sin(beta), side * np.cos(beta)])  # face normal in (x, u), u = R (theta_part - theta_hub)
    rng = np.random.default_rng(3)
    in_contact = 0
    for _ in range(200):
        th = [SY.ring_gap + rng.uniform(-2e-5, 4e-5), 0.2 + rng.uniform(-1e-3, 1e-3), 0.2]
        om = [rng.normal() * 0.05, 40.0 + rng.normal() * 2.0, 40.0]
        L0v, L1v, grad, books, D = (np.asarray(v).ravel() for v in fn(th, om))
        spring = np.asarray(fn(th, [0.0, 40.0, 40.0])[0]).ravel()  # no relative motion: no damping, no friction
        assert spring == pytest.approx(grad, rel=1e-12, abs=1e-12 * (np.max(np.abs(grad)) + 1e-30))
        assert L1v[2] == pytest.approx(-L1v[1], rel=1e-12, abs=1e-300)  # the hub takes the reaction
        Fn = -np.array([L0v[0], L0v[1] / R]) @ n  # the normal force, >= 0
        f = np.array([L1v[0] - L0v[0], (L1v[1] - L0v[1]) / R])  # the friction force in (x, u)
        assert Fn >= 0 and abs(f @ n) <= 1e-9 * (np.linalg.norm(f) + 1e-300)
        assert np.linalg.norm(f) <= 0.2 * Fn * (1 + 1e-9)
        assert f @ np.array([om[0], R * (om[1] - om[2])]) <= 0.0
        scale = np.abs(L1v) @ np.abs(om) + D
        assert D >= 0 and abs(books) <= 1e-9 * (scale + 1e-300)
        in_contact += Fn > 0
    assert in_contact > 100


# ----------------------------------------------------------------------------- cone squeeze film

def reynolds_squeeze_rate(F_axial, h, R, alpha, b, eta, nodes=201):
    """dh/dt [m/s] of a parallel film of thickness h between cone surfaces under the axial force F_axial.

    The Reynolds equation of the film, unwrapped into a strip of width b (along the
    cone generatrix) and length 2 pi R, with no flow along the circumference:
    d/dy (h^3/(12 eta) dp/dy) = dh/dt, p = 0 at both edges. Solved here by central
    finite differences for dh/dt = -1 m/s; the load is linear in dh/dt. The normal
    load that the film carries is F_axial / sin(alpha) (the cone's half angle alpha).
    """
    y = np.linspace(0.0, b, nodes)
    dy = y[1] - y[0]
    n = nodes - 2
    A = (np.diag(-2.0 * np.ones(n)) + np.diag(np.ones(n - 1), 1) + np.diag(np.ones(n - 1), -1)) / dy**2
    rhs = np.full(n, 12 * eta * -1.0 / h**3)
    p = np.concatenate([[0.0], np.linalg.solve(A, rhs), [0.0]])
    load_per_unit_rate = 2 * np.pi * R * simpson(p, x=y)  # N per (m/s) of thinning
    return -(F_axial / np.sin(alpha)) / load_per_unit_rate


def cone_rate_function(F_axial):
    comp = ConeClutch("cone", "R2", "P2", "wiping", SY.cone_radius, SY.cone_angle, SY.cone_width, SY.mu_dynamic,
                      SY.oil_viscosity, SY.film_free, axial_force=lambda s: F_axial)
    h = ca.SX.sym("h")
    s = State({"R2": ca.SX(0), "P2": ca.SX(0)}, {"R2": ca.SX(0), "P2": ca.SX(0)}, {}, {"cone.film": h})
    return ca.Function("dh", [h], [comp.rates(s)["cone.film"]])


@pytest.mark.parametrize("F_axial", [50.0, 1000.0, 8000.0])
def test_cone_squeeze_rate_is_the_reynolds_film(F_axial):
    rate = cone_rate_function(F_axial)
    for h in (SY.film_contact, 2e-5, SY.film_dry):
        expected = reynolds_squeeze_rate(F_axial, h, SY.cone_radius, SY.cone_angle, SY.cone_width,
                                         SY.oil_viscosity)
        assert float(rate(h)) == pytest.approx(expected, rel=1e-9)


def test_cone_film_thins_as_the_closed_form_for_constant_force():
    """dh/dt = -K h^3 (K from the Reynolds film) gives h(t) = h0/sqrt(1 + 2 K h0^2 t); the wiping time
    to film_dry at 1 kN is (1/h_dry^2 - 1/h0^2)/(2K), about 1.5 ms with the reference values."""
    F = 1000.0
    h0, h_dry = SY.film_contact, SY.film_dry
    K = -reynolds_squeeze_rate(F, 1.0, SY.cone_radius, SY.cone_angle, SY.cone_width, SY.oil_viscosity)
    t_dry = (1 / h_dry**2 - 1 / h0**2) / (2 * K)
    rate = cone_rate_function(F)
    dry = lambda t, y: y[0] - h_dry  # noqa: E731
    dry.terminal = True
    sol = solve_ivp(lambda t, y: [float(rate(y[0]))], (0.0, 2 * t_dry), [h0], method="LSODA", rtol=1e-11,
                    atol=1e-20, dense_output=True, events=dry)
    ts = np.linspace(0.0, t_dry, 50)
    np.testing.assert_allclose(sol.sol(ts)[0], h0 / np.sqrt(1 + 2 * K * h0**2 * ts), rtol=1e-7)
    assert sol.t_events[0][0] == pytest.approx(t_dry, rel=1e-6)
    assert 1.3e-3 < t_dry < 1.6e-3


# ----------------------------------------------------------------------------- orifice

CD, AREA, RHO, P_LAM = AC.discharge_coefficient, AC.valve_area, AC.oil_density, AC.laminar_pressure


def q(dp):
    return float(orifice_flow(ca.DM(dp), AREA, CD, RHO, P_LAM))


@pytest.mark.parametrize("sign", [+1.0, -1.0])
def test_orifice_turbulent_limit_is_bernoulli(sign):
    """|dp| >> p_lam: Q -> cd A sqrt(2|dp|/rho) sign(dp), relative error (p_lam/dp)^2/4 to leading order."""
    for ratio in (10.0, 100.0, 1e3, 1e4, 1e5):
        dp = sign * ratio * P_LAM
        bernoulli = sign * CD * AREA * np.sqrt(2 * abs(dp) / RHO)
        err = q(dp) / bernoulli - 1
        assert -(1 / ratio) ** 2 / 4 * (1 + 1e-6) <= err <= 0
        assert err == pytest.approx(-(1 / ratio) ** 2 / 4, rel=0.01, abs=1e-15)
    # at a 10 MPa line pressure the flow is the turbulent one to (p_lam/10 MPa)^2/4 = 1e-6
    assert q(10e6) == pytest.approx(CD * AREA * np.sqrt(2 * 10e6 / RHO), rel=1.01e-6)


def test_orifice_is_continuous_through_the_laminar_transition():
    """Linear at zero (slope cd A sqrt(2/(rho p_lam))), odd, increasing, and Lipschitz with that slope
    everywhere: no jump at the laminar/turbulent switch (|dp| = p_lam gives 2^-1/4 of Bernoulli)."""
    x = ca.SX.sym("dp")
    slope_fn = ca.Function("s", [x], [ca.jacobian(orifice_flow(x, AREA, CD, RHO, P_LAM), x)])
    slope0 = CD * AREA * np.sqrt(2 / (RHO * P_LAM))
    assert float(slope_fn(0.0)) == pytest.approx(slope0, rel=1e-12)
    assert q(1e-3 * P_LAM) == pytest.approx(slope0 * 1e-3 * P_LAM, rel=1e-6)
    assert q(P_LAM) == pytest.approx(2 ** -0.25 * CD * AREA * np.sqrt(2 * P_LAM / RHO), rel=1e-12)
    dps = np.concatenate([np.linspace(-3, 3, 6001) * P_LAM, [-P_LAM, P_LAM, 0.0]])
    Q = np.array([q(d) for d in dps])
    assert np.all(Q[np.argsort(dps)][1:] >= Q[np.argsort(dps)][:-1])  # increasing
    np.testing.assert_allclose(np.array([q(-d) for d in dps]), -Q, rtol=0, atol=1e-30)  # odd
    slopes = np.array([float(slope_fn(d)) for d in dps])
    assert np.all((slopes > 0) & (slopes <= slope0 * (1 + 1e-12)))
    for edge in (-P_LAM, 0.0, P_LAM):
        for h in (1.0, 1e-3, 1e-6):
            assert abs(q(edge + h) - q(edge - h)) <= 2 * h * slope0 * (1 + 1e-9)


# ----------------------------------------------------------------------------- chamber

def chamber(source="line"):
    if source == "line":
        return Chamber("A", "sleeve", AC.piston_area_apply, AC.dead_volume_apply, +1, 0.0, "line", "valve",
                       AC.bulk_modulus, RHO, CD, AREA, P_LAM)
    return Chamber("B", "sleeve", AC.piston_area_release, AC.dead_volume_release, -1, SY.travel, "tank", None,
                   AC.bulk_modulus, RHO, CD, AREA, P_LAM)


def bernoulli_laminar(dp, area):
    """The orifice law of docs/simulation.md 2.2, written out here."""
    return CD * area * np.sqrt(2 / RHO) * dp / (dp**2 + P_LAM**2) ** 0.25


@settings(max_examples=100, deadline=None)
@given(x=st.floats(0.0, SY.travel), p=st.just(0.0) | st.floats(1.0, 12e6), p_L=st.just(0.0) | st.floats(1.0, 12e6),
       opening=st.floats(0.0, 1.0),
       v=st.sampled_from([0.0, 0.0, 0.3, -0.3]), source=st.sampled_from(["line", "tank"]))
def test_chamber_pressure_follows_compressibility(x, p, p_L, opening, v, source):
    """dp/dt = beta/V(x) (Q - dV/dt): with the piston still, beta/V Q; the power books close
    (input - dissipation = p Q = stored + p dV/dt, the work on the piston)."""
    comp = chamber(source)
    name = comp.state_name
    s = dm_state({"sleeve": x}, {"sleeve": v}, {"p_L": p_L}, {name: p, "valve": opening})
    if source == "line":
        V, dV, Q = AC.dead_volume_apply + AC.piston_area_apply * x, AC.piston_area_apply * v, \
            bernoulli_laminar(p_L - p, opening * AREA)
    else:
        V, dV, Q = AC.dead_volume_release + AC.piston_area_release * (SY.travel - x), -AC.piston_area_release * v, \
            bernoulli_laminar(0.0 - p, AREA)
    rate = float(comp.rates(s)[name])
    assert float(comp.volume(s)) == pytest.approx(V, rel=1e-14)
    tol = 1e-12 * AC.bulk_modulus / V * (abs(Q) + abs(dV))  # rounding where inflow and piston nearly cancel
    assert rate == pytest.approx(AC.bulk_modulus / V * (Q - dV), rel=1e-9, abs=tol)
    if v == 0.0:
        assert rate == pytest.approx(AC.bulk_modulus / V * Q, rel=1e-9, abs=tol)
    books = float(comp.input_power(s)) - float(comp.dissipation(s))  # p_src Q - (p_src - p) Q: cancels
    tol = 1e-14 * (max(p_L, p) * abs(Q) + p * abs(dV))
    assert books == pytest.approx(p * Q, rel=1e-9, abs=tol)
    assert books == pytest.approx(float(comp.stored_power(s)) + p * dV, rel=1e-9, abs=tol)


# ----------------------------------------------------------------------------- detent, end stop

def _law(comp, x, v=0.0):
    s = dm_state({"sleeve": x}, {"sleeve": v})
    return float(comp.loads(s)["sleeve"]), float(comp.potential(s)), float(comp.dissipation(s))


def test_detent_force_displacement():
    """F = -k x (1 - x/L) on [0, L], -k x below 0, 0 beyond L; V = k (x^2/2 - x^3/(3L)); F = -dV/dx;
    continuous at 0 and L; the largest holding force k L/4 at L/2."""
    k, L = AC.detent_k, AC.detent_travel
    comp = Detent("detent", "sleeve", k, L)
    for x in np.concatenate([np.linspace(-0.5 * L, 2 * L, 251), [0.0, L, 0.5 * L]]):
        F, V, D = _law(comp, x)
        if x < 0:
            Fx, Vx = -k * x, 0.5 * k * x**2
        elif x <= L:
            Fx, Vx = -k * x * (1 - x / L), k * (x**2 / 2 - x**3 / (3 * L))
        else:
            Fx, Vx = 0.0, k * L**2 / 6
        assert F == pytest.approx(Fx, rel=1e-12, abs=1e-12 * k * L) and V == pytest.approx(Vx, rel=1e-12, abs=1e-18)
        assert D == 0.0
    assert _law(comp, 0.5 * L)[0] == pytest.approx(-k * L / 4, rel=1e-12)
    for edge in (0.0, L):
        for h in (1e-6 * L, 1e-9 * L):
            (Fa, Va, _), (Fb, Vb, _) = _law(comp, edge - h), _law(comp, edge + h)
            assert abs(Fa - Fb) <= 2.01 * k * h and abs(Va - Vb) <= 2.01 * k * L * h
    xs = ca.SX.sym("x")
    s = State({"sleeve": xs}, {"sleeve": ca.SX(0)})
    grad = ca.Function("g", [xs], [-ca.jacobian(comp.potential(s), xs), comp.loads(s)["sleeve"]])
    for x in np.linspace(-0.4 * L, 1.8 * L, 23):
        minus_dV, F = (float(v) for v in grad(x))
        assert minus_dV == pytest.approx(F, rel=1e-12, abs=1e-12 * k * L)


def test_end_stop_force_displacement():
    """Beyond ``position``: -(k pen + c v), never pulling (clipped at 0); nothing before it;
    V = k pen^2/2, D = (F - k pen) v >= 0."""
    k, c, x0 = AC.stop_k, AC.stop_c, SY.travel
    comp = EndStop("stop", "sleeve", x0, k, c)
    rng = np.random.default_rng(4)
    for _ in range(300):
        pen = rng.uniform(-1e-4, 1e-4)
        v = rng.choice([0.0, rng.normal() * 0.5])
        F, V, D = _law(comp, x0 + pen, v)
        push = max(k * pen + c * v, 0.0) if pen > 0 else 0.0
        assert F == pytest.approx(-push, rel=1e-9, abs=1e-9 * k * 1e-4)
        assert F <= 0.0  # pushes the sleeve back, never pulls it on
        assert V == pytest.approx(0.5 * k * max(pen, 0.0) ** 2, rel=1e-9, abs=1e-30)
        assert D >= 0.0 and D == pytest.approx((push - k * max(pen, 0.0)) * v, rel=1e-9, abs=1e-9)
    assert _law(comp, x0 + 1e-5)[0] == pytest.approx(-k * 1e-5, rel=1e-12)
    assert _law(comp, x0 - 1e-12, v=5.0)[0] == 0.0


# ----------------------------------------------------------------------------- lock-up impulse

def _side_inertia(model, body, p):
    """Inertia of the coordinate that carries ``body``, referred to ``body``: sum J_b (s_b/s_body)^2 [kg m^2]."""
    i, s_ref = model.coordinate_of(body)
    J = dict(zip(model.body_names, np.asarray(model.body_inertia(p)).ravel()))
    members = model.coordinates[i].members
    return sum(J[b] * (s / s_ref) ** 2 for b, s in members.items()), set(members)


@pytest.fixture(scope="module")
def lockups():
    """Real no-backlash engagements at 10 MPa with both chamfer alignments (slip of either sign at lock-up)."""
    sim = Simulator(REF, profiles.constant(10e6), "no-backlash", Options(rtol=1e-7, atol=1e-9))
    return [sim.run(c) for c in (+1, -1)]


def test_lockup_impulse_is_the_reduced_inertia_times_the_slip(lockups):
    """J_eff = J_g J_h/(J_g + J_h) of the gear side (G2, P2 through the gear-2 mesh) and the hub side
    (S2 and the ring on its lugs) just before the trap, times the slip omega_P2 - omega_S2 there."""
    model = build(REF, "no-backlash", "stage:dog_indexing")  # the stage the trap ends
    J_g, gear_side = _side_inertia(model, "P2", model.p0)
    J_h, hub_side = _side_inertia(model, "S2", model.p0)
    g2 = REF.gear2
    assert gear_side == {"G2", "P2"} and J_g == pytest.approx(g2.J_pinion + g2.ratio**2 * g2.J_gear, rel=1e-14)
    assert hub_side == {"S2", "R2"} and J_h == pytest.approx(REF.sync2.J_hub + SY.ring_J, rel=1e-14)
    j_eff = metrics.reduced_inertia(J_g, J_h)
    slips = []
    for res in lockups:
        assert [s["name"] for s in res.stages][-2:] == ["dog_indexing", "engaged"]
        t_lock = res.lockup["t_s"]
        at = np.flatnonzero(res.t == t_lock)
        assert len(at) >= 2, "the trajectory should hold the state on both sides of the lock-up event"
        before, after = at[0], at[-1]
        w_g, w_h = res.signals["omega_P2"][before], res.signals["omega_S2"][before]
        slips.append(w_g - w_h)
        impulse = metrics.lockup_impulse(j_eff, w_g - w_h)
        assert abs(impulse) > 1e-3  # a real impact
        assert res.lockup["impulse_nms"] == pytest.approx(abs(impulse), rel=1e-9)
        # plastic impact: one common speed after, the momentum of the two sides kept
        w_c = (J_g * w_g + J_h * w_h) / (J_g + J_h)
        assert res.signals["omega_P2"][after] == pytest.approx(w_c, rel=1e-9)
        assert res.signals["omega_S2"][after] == pytest.approx(w_c, rel=1e-9)
    assert slips[0] * slips[1] < 0  # the two alignments index the gear in opposite directions
