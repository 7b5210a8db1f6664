"""Small-signal response to the line-pressure command during blocking.

The line pressure ``p_L`` [Pa] acts on the driveline only while the cone carries
torque. In the ``blocking`` stage of the stage table (:mod:`dctctrl.stages`) the
path is: solenoid valve and orifice -> apply chamber pressure ``p_A`` -> piston
force -> sleeve pressed onto the ring chamfers -> axial cone force ``F_axial`` ->
dry cone torque ``mu_dynamic * F_axial * R_c / sin(alpha)`` between the blocker
ring (on the hub ``S2``) and gear 2. This module linearises the blocking stage's
own ``f(x, u, p)`` with CasADi jacobians -- the simulator's dynamics, no second
copy -- into a named ``control.StateSpace`` from ``p_L`` (and the engine inputs)
to the propshaft element speeds.

Operating point (:func:`blocking_operating_point`)
---------------------------------------------------
The blocking stage has no equilibrium: the cone decelerates the gear branch
until the slip is zero. The point is therefore taken from a simulated engagement
at constant line pressure (default 2 MPa), half-way through its first blocking
stage:

* **driveline** (every body angle and speed): the simulated state at that
  instant. The Jacobian depends on the speeds through the speed-dependent losses
  (engine map, clutch-2 drag, road load); linearising at the pre-command speeds
  instead changes the response to a pressure step by 5-8% within 10 ms (measured
  on the reference model against a finite-difference simulation), so the
  simulated speeds are used;
* **actuator** (valve opening, chamber pressures, sleeve position and speed):
  solved as the quasi-steady equilibrium of its own equations with the driveline
  held, i.e. valve open, ``p_A = p_L``, ``p_B = 0`` and the sleeve at rest where
  the chamfer contact balances the piston. The actuator settles in well under
  a millisecond, so the simulated state at mid-blocking agrees with it (at 2 MPa:
  ``p_A`` within 2 Pa, the sleeve within 0.1 um); the equilibrium makes the
  small-signal linearisation of the orifice (laminar about zero pressure drop) exact.

Rigid-body motion: the angles are absolute, as in :func:`dctctrl.linear.linearize`.
The blocking stage has two rigid-body motions, the driveline and the gear-2
branch (clutch 2 open, held only by its drag and the cone): two zero eigenvalues,
in the angles only. The cone torque is internal to the powertrain -- it passes
momentum from the gear branch to the hub side -- so it does not accelerate the
whole, and the response from ``p_L`` to a speed is finite at 0 Hz. Three
frequency ranges (reference model, 2 MPa):

* below the drag relaxation of the gear branch (a real pole at 0.17 Hz: branch
  inertia over the slope of the clutch-2 drag, which depends on the clutch-2 slip
  at the point) the drag hands the torque on to the engine side;
* from there to the first elastic mode (5.6 Hz) the driveline integrates the cone
  torque, phase near -90 deg: the drift of the speeds during blocking;
* above, the elastic modes; in the 300-5000 Hz clonk band the propshaft modes.

The path to the cone torque has the static gain
``dT_cone/dp_L = mu_dynamic * R_c * A_A / sin(alpha)`` (:func:`static_cone_torque_gain`),
and above about 20 Hz 0.93 of it on the reference model: the blocked sleeve's
regularised chamfer friction (``synchronizer.sliding_speed_ref``) acts as a stiff
damper, with a real pole of the sleeve at 19 Hz, and shares the piston force
with the chamfer normal.

Lash (``backlash`` variant): linearised with every lash width set to zero, i.e.
every lash in contact, as :func:`dctctrl.linear.operating_point` does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dctctrl import profiles
from dctctrl.errors import SolverError
from dctctrl.linear import jacobians, output_map
from dctctrl.params import PowertrainParams
from dctctrl.stages import Stage

#: The stage whose dynamics are linearised.
STAGE = "blocking"
#: Actuator states solved for their quasi-steady equilibrium (the rest is the simulated state).
ACTUATOR_STATES = ("x_sleeve", "v_sleeve", "valve_apply.opening", "chamber_A.pressure", "chamber_B.pressure")


@dataclass
class BlockingPoint:
    """A blocking-stage operating point.

    Attributes
    ----------
    stage : :class:`dctctrl.stages.Stage`
        The blocking stage (``stage.model.f(x, u, p)``).
    x : ndarray
        State, in ``stage.model.state_names`` order (SI units of each state).
    u : ndarray
        Inputs ``throttle`` [-], ``T_e`` [N m], ``p_L`` [Pa].
    p : ndarray
        Parameter vector of the stage table, lash widths zero.
    pressure_pa : float
        Constant line pressure of the engagement the point is taken from [Pa].
    t_s : float
        Time of the point after the pressure command [s].
    blocking_window_s : tuple of float
        Start and end of that first blocking stage [s].
    simulated_x : ndarray
        The simulated state at ``t_s`` before the actuator was solved for (for checks).
    """

    stage: Stage
    x: np.ndarray
    u: np.ndarray
    p: np.ndarray
    pressure_pa: float
    t_s: float
    blocking_window_s: tuple
    simulated_x: np.ndarray

    def signals(self) -> dict:
        """The stage's output signals at the point (``stage.output_names`` -> value, SI units)."""
        y = np.asarray(self.stage.y(self.x, self.u, self.p)).ravel()
        return dict(zip(self.stage.output_names, map(float, y)))


def static_cone_torque_gain(params: PowertrainParams) -> float:
    """``dT_cone/dp_L`` at rest [N m/Pa]: ``mu_dynamic * R_c * A_A / sin(alpha)``.

    At DC the apply chamber holds the line pressure and the blocked sleeve passes
    the piston force ``p_A * A_A`` to the ring chamfers unchanged.
    """
    sy, a = params.synchronizer, params.actuator
    return sy.mu_dynamic * sy.cone_radius * a.piston_area_apply / math.sin(sy.cone_angle)


def _simulated_state(stage: Stage, signals: dict, i: int) -> np.ndarray:
    """The stage state at sample ``i`` of a run's signals.

    A coordinate's position and speed are those of its root body (ratio 1, offset 0),
    which the run records as ``theta_<body>`` / ``omega_<body>``; the internal states
    carry the names of the stage's output signals below.
    """
    m = stage.model
    n = len(m.coordinates)
    internal = {"valve_apply.opening": "valve_opening", "chamber_A.pressure": "p_A",
                "chamber_B.pressure": "p_B", "cone.film": "film"}
    x = np.zeros(m.nx)
    for k, c in enumerate(m.coordinates):
        x[k], x[n + k] = signals[f"theta_{c.name}"][i], signals[f"omega_{c.name}"][i]
    for k, z in enumerate(m.internal):
        x[2 * n + k] = signals[internal[z.name]][i]
    return x


def blocking_operating_point(params: PowertrainParams, variant: str = "no-backlash", pressure_pa: float = 2e6,
                             chamfer: int = +1) -> BlockingPoint:
    """Operating point half-way through the first blocking stage at constant ``pressure_pa`` [Pa].

    See the module docstring for why the driveline state is simulated and the
    actuator state solved.

    Raises
    ------
    InputError
        ``pressure_pa`` above ``actuator.p_max``.
    SolverError
        The engagement has no blocking stage, or the actuator equilibrium is not found.
    """
    from dctctrl.simulate import Simulator  # simulate imports linear; imported here to keep the layers apart

    sim = Simulator(params, profiles.constant(pressure_pa), variant)
    run = sim.run(chamfer)
    window = next(((s["start_s"], s["end_s"]) for s in run.stages if s["name"] == STAGE and s["end_s"] > s["start_s"]),
                  None)
    if window is None:
        raise SolverError(f"no blocking stage in the engagement at {pressure_pa / 1e6:g} MPa "
                          f"(stages: {', '.join(s['name'] for s in run.stages)}); choose another pressure")
    t_mid = 0.5 * (window[0] + window[1])
    i = int(np.argmin(np.abs(run.t - t_mid)))
    # the run records the post-transfer state at an event under the new stage: keep clear of both ends
    if not window[0] < run.t[i] < window[1]:
        raise SolverError(f"the blocking stage at {pressure_pa / 1e6:g} MPa is too short to sample")
    stage = sim.table.stages[STAGE]
    m = stage.model
    x_sim = _simulated_state(stage, run.signals, i)

    # stage parameters on entry to blocking: follow the table's edges from the initial state
    # (the resets read the slip sign and the ring's lug angle, which free fly does not change)
    x0, q = sim.initial_state(), sim.table.initial_parameters(chamfer)
    x0, q = sim.transfer("free_fly_1", "cone contact", x0, q)
    _, q = sim.transfer("cone_wiping", "film dry", x0, q)
    slip = run.signals["slip"][i]
    if np.sign(slip) != q[sim.table.p_names.index("stage.cone_sign")]:
        raise SolverError(f"the cone slip at mid-blocking ({slip:g} rad/s) runs against the slip sign the stage "
                          "was entered with")
    p = np.where([n.endswith(".lash") for n in m.p_names], 0.0, q)  # every lash in contact

    u = m.u0(throttle=params.operating_point.throttle, p_L=pressure_pa)
    idx = [m.state_names.index(s) for s in ACTUATOR_STATES]
    x = x_sim.copy()
    xs = ca.SX.sym("x", m.nx)
    res = m.f(xs, u, p)[idx]
    newton = ca.Function("actuator_equilibrium", [xs], [res, ca.jacobian(res, xs[idx])])
    scale = np.array([1e-3, 1e-3, 1.0, max(pressure_pa, 1.0), max(pressure_pa, 1.0)])  # m, m/s, -, Pa, Pa
    for _ in range(30):
        r, J = (np.asarray(v) for v in newton(x))
        step = np.linalg.solve(J, r.ravel())
        x[idx] -= step
        if np.max(np.abs(step) / scale) < 1e-12:
            break
    else:
        raise SolverError(f"the actuator equilibrium of the blocking stage at {pressure_pa / 1e6:g} MPa did not "
                          "converge")
    return BlockingPoint(stage, x, u, p, float(pressure_pa), float(run.t[i]), window, x_sim)


def linearize_blocking(params: PowertrainParams, variant: str = "no-backlash", pressure_pa: float = 2e6,
                       signals: tuple = (), point: BlockingPoint | None = None) -> control.StateSpace:
    """The blocking stage linearised about :func:`blocking_operating_point`.

    Parameters
    ----------
    params : PowertrainParams
    variant : {"no-backlash", "backlash"}
    pressure_pa : float
        Constant line pressure of the engagement the point is taken from [Pa].
    signals : tuple of str
        Extra outputs among the stage's output signals (e.g. ``"p_A"`` [Pa],
        ``"F_axial"`` [N], ``"T_cone"`` [N m]), after the speeds.
    point : BlockingPoint, optional
        A point already found (skips the simulation).

    Returns
    -------
    control.StateSpace
        States ``model.state_names``; inputs ``throttle`` [-], ``T_e`` [N m], ``p_L``
        [Pa]; outputs ``omega_SH<i>`` (each propshaft element) and ``omega_T``
        [rad/s], then ``signals``. The operating point is attached as
        ``sys.blocking_point``.
    """
    pt = blocking_operating_point(params, variant, pressure_pa) if point is None else point
    m = pt.stage.model
    A, B = jacobians(m, pt.x, pt.u, pt.p)
    names, C = output_map(m, params)
    D = np.zeros((C.shape[0], m.nu))
    if signals:
        unknown = [s for s in signals if s not in pt.stage.output_names]
        if unknown:
            raise ValueError(f"unknown blocking-stage signal(s) {unknown}; known: {pt.stage.output_names}")
        y = pt.stage.output_expr[[pt.stage.output_names.index(s) for s in signals]]
        fn = ca.Function("CD", [m.x_sym, m.u_sym, m.p_sym], [ca.jacobian(y, m.x_sym), ca.jacobian(y, m.u_sym)])
        Cs, Ds = (np.asarray(v) for v in fn(pt.x, pt.u, pt.p))
        C, D, names = np.vstack([C, Cs]), np.vstack([D, Ds]), [*names, *signals]
    import control  # imported on use, as in dctctrl.linear

    sys = control.ss(A, B, C, D, states=m.state_names, inputs=m.input_names, outputs=names,
                     name=f"{params.name}:{variant}:{STAGE}@{pressure_pa / 1e6:g}MPa")
    sys.blocking_point = pt
    return sys
