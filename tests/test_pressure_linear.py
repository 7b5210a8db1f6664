"""Line-pressure command to propshaft speeds: the blocking stage linearised."""

import math

import control
import numpy as np
import pytest

from dctctrl import linear, pressure_linear, profiles, simulate
from dctctrl.powertrain import build

P0 = 2e6  # Pa, the default operating point's line pressure


@pytest.fixture(scope="module")
def sys_p(ref):
    return pressure_linear.linearize_blocking(ref, "no-backlash", P0, signals=("p_A", "F_axial", "T_cone"))


def _h(sys, inp, out, f_hz):
    return linear.frequency_response(sys, [inp], [out], np.atleast_1d(f_hz))[(out, inp)]


def test_operating_point_is_mid_blocking_with_the_actuator_settled(ref, sys_p):
    pt = sys_p.blocking_point
    t0, t1 = pt.blocking_window_s
    assert pt.t_s == pytest.approx(0.5 * (t0 + t1), abs=1e-5)
    s = pt.signals()
    a = ref.actuator
    # quasi-steady actuator: valve open, apply chamber at the line pressure, release vented, sleeve at rest
    assert s["valve_opening"] == pytest.approx(1.0, abs=1e-12)
    assert s["p_A"] == pytest.approx(P0, rel=1e-12) and abs(s["p_B"]) < 1e-6
    assert abs(s["v_sleeve"]) < 1e-12
    assert s["F_axial"] == pytest.approx(P0 * a.piston_area_apply, rel=1e-9)
    # the simulated engagement had reached that equilibrium by mid-blocking
    names = pt.stage.model.state_names
    for k, tol in (("chamber_A.pressure", 1e-5 * P0), ("x_sleeve", 1e-7), ("valve_apply.opening", 1e-4)):
        i = names.index(k)
        assert abs(pt.simulated_x[i] - pt.x[i]) < tol, k
    # the slip is still positive (the cone slides) and the point is in the blocking stage's own equations
    assert s["slip"] > 1.0 and s["T_cone"] == pytest.approx(pressure_linear.static_cone_torque_gain(ref) * P0)


def test_state_space_is_named(sys_p, ref):
    assert sys_p.input_labels == ["throttle", "T_e", "p_L"]
    assert sys_p.output_labels[:5] == ["omega_SH1", "omega_SH2", "omega_SH3", "omega_SH4", "omega_T"]
    assert sys_p.state_labels == sys_p.blocking_point.stage.model.state_names
    assert "x_sleeve" in sys_p.state_labels and "chamber_A.pressure" in sys_p.state_labels


def test_cone_torque_static_gain_is_mu_r_area_over_sin_alpha(ref, sys_p):
    """DC: p_A = p_L, the blocked sleeve passes p_A*A_A, the cone turns it into mu*F*R/sin(alpha)."""
    sy, a = ref.synchronizer, ref.actuator
    k_t = sy.mu_dynamic * sy.cone_radius * a.piston_area_apply / math.sin(sy.cone_angle)
    assert k_t == pytest.approx(0.1 * 0.022 * 5e-4 / math.sin(0.11), rel=1e-12)  # N m/Pa, reference: 1.00e-5
    f = 1e-4  # Hz: the actuator path has a finite DC gain (no integrator on it)
    assert _h(sys_p, "p_L", "p_A", f)[0] == pytest.approx(1.0, abs=1e-6)
    assert _h(sys_p, "p_L", "F_axial", f)[0] == pytest.approx(a.piston_area_apply, rel=1e-5)
    assert _h(sys_p, "p_L", "T_cone", f)[0] == pytest.approx(k_t, rel=1e-5)


def test_low_frequency_speed_response_is_cone_torque_into_the_open_driveline(ref, sys_p):
    """Independent route: below the first elastic mode, p_L -> speed equals K_T times the response to an ideal
    slipping-synchronizer torque in the *open* powertrain model (no hydraulics, no sleeve, no chamfers),
    linearised at the same driveline state."""
    pt = sys_p.blocking_point
    mb = pt.stage.model
    mo = build(ref, "no-backlash", "open")
    nb, no = len(mb.coordinates), len(mo.coordinates)
    xo = np.zeros(mo.nx)
    for k, c in enumerate(mo.coordinates):
        j = [cc.name for cc in mb.coordinates].index(c.name)
        xo[k], xo[no + k] = pt.x[j], pt.x[nb + j]
    A, B = linear.jacobians(mo, xo, mo.u0(throttle=ref.operating_point.throttle), mo.p0)
    names, C = linear.output_map(mo, ref)
    sys_o = control.ss(A, B, C, 0, inputs=mo.input_names, outputs=names)
    k_t = pressure_linear.static_cone_torque_gain(ref)
    f = np.array([0.05, 0.2, 0.5])  # Hz, below the 5.6 Hz first elastic mode
    for o in names:
        ratio = _h(sys_p, "p_L", o, f) / (k_t * _h(sys_o, "T_sync", o, f))
        np.testing.assert_allclose(ratio, 1.0, atol=2e-3, err_msg=o)
    # the cone torque is internal (gear branch against hub): no integrator, a finite response at 0 Hz,
    # but between the branch's drag relaxation (0.17 Hz) and the first mode the driveline integrates it
    lam = np.linalg.eigvals(sys_p.A)
    # zero eigenvalues: the two rigid-body angles (driveline, gear branch) and the dry cone's frozen film
    assert np.sum(np.abs(lam) < 1e-6) == 3
    # (0 Hz itself is singular in the angles, which the speeds do not see): flat below the road-load pole
    h_dc = np.abs(_h(sys_p, "p_L", "omega_SH1", np.array([1e-6, 1e-5])))
    assert h_dc[0] == pytest.approx(h_dc[1], rel=1e-2)
    phase = np.degrees(np.angle(_h(sys_p, "p_L", "omega_SH1", np.array([0.6, 1.0]))))
    assert np.all((phase > -90) & (phase < -60))


def test_step_response_matches_a_finite_difference_simulation(ref, sys_p):
    """A 2 kPa step (0.1%, well below the orifice's laminar pressure) at the operating point's instant:
    the difference of two hybrid simulations follows the linear model's step response for 10 ms, clonk-band
    ringing included."""
    pt = sys_p.blocking_point
    ts, dp = pt.t_s, 2e3
    sim = simulate.Simulator(ref, profiles.step(P0, P0 + 1e-2, ts), options=simulate.Options(rtol=1e-10, atol=1e-12))
    base = sim.run()
    pert = sim.run(profile=profiles.step(P0, P0 + dp, ts))  # same breakpoints, same output grid
    assert pert.stage_window("blocking")[0] < ts + 0.01 < pert.stages[2]["end_s"]
    sel = (base.t >= ts) & (base.t <= ts + 0.01)
    t = base.t[sel]
    for o in ("omega_SH1", "omega_SH4"):
        d = np.interp(t, pert.t, pert.signals[o]) - base.signals[o][sel]
        sub = sys_p[[sys_p.output_labels.index(o)], [sys_p.input_labels.index("p_L")]]
        y = np.asarray(control.forced_response(sub, T=t - ts, U=np.full(t.size, dp)).outputs).ravel()
        assert np.max(np.abs(d)) > 1e-4  # rad/s: a response far above the integration noise (~2e-7)
        assert np.max(np.abs(y - d)) < 0.01 * np.max(np.abs(d)), o
        # the ringing in the clonk band is there in both: detrended, the linear model still matches
        ring_d, ring_y = d - np.polyval(np.polyfit(t, d, 1), t), y - np.polyval(np.polyfit(t, y, 1), t)
        assert np.max(np.abs(ring_y - ring_d)) < 0.05 * np.max(np.abs(ring_d)), o
