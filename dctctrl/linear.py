"""Linear analysis: operating point, exact linearisation, modes, mode shapes, Bode.

The linear model is ``control.StateSpace`` with named states (``theta_*``,
``omega_*``), inputs (``throttle``, ``T_e``, ``T_sync``) and outputs (the
propshaft element speeds ``omega_SH*`` and the wheel speed ``omega_T``). Its
matrices are CasADi jacobians of the assembled ``f`` -- exact, not finite
differences.

The angles are absolute, so the rigid-body mode is kept explicit: one zero
eigenvalue of the stiffness part ``-M^-1 K``. Elastic modes are the complex
eigenvalue pairs of ``A``; their damped natural frequency is ``Im(lambda)/2pi``
and damping ratio ``-Re(lambda)/|lambda|``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from dctctrl.assembly import Model
from dctctrl.errors import SolverError

from dctctrl.params import PowertrainParams
from dctctrl.powertrain import build, propshaft_bodies



@dataclass
class OperatingPoint:
    """State and input about which the model is linearised."""

    x: np.ndarray
    u: np.ndarray
    acceleration: float  # rad/s^2 of the wheel, rigid-body acceleration of the quasi-static state
    p: np.ndarray  # parameters the point belongs to (lash widths zero: every lash in contact)


def lash_free_parameters(model: Model, p: np.ndarray | None = None) -> np.ndarray:
    """The parameters ``p`` (default: the nominal ones) with every lash width set to zero (every contact closed)."""
    p = (model.p0 if p is None else np.asarray(p, float)).copy()
    for i, name in enumerate(model.p_names):
        if name.endswith(".lash"):
            p[i] = 0.0
    return p


def stiffness_jacobian(model: Model) -> ca.Function:
    """``(x, u, p) -> d(qddot)/dq``, i.e. ``-M^-1 K`` (N m/rad per kg m^2)."""
    n = len(model.coordinates)
    return ca.Function("dqdd_dq", [model.x_sym, model.u_sym, model.p_sym],
                       [ca.jacobian(model.xdot_expr[n:2 * n], model.x_sym[:n])])


def rigid_body_pattern(model: Model) -> np.ndarray:
    """Coordinate speeds of the rigid-body motion, scaled to unit wheel speed.

    The null vector of the stiffness part of ``A`` with every lash closed.
    """
    K = np.asarray(stiffness_jacobian(model)(np.zeros(model.nx), np.zeros(model.nu), lash_free_parameters(model)))
    r = np.linalg.svd(K)[2][-1]
    iT, sT = model.coordinate_of("T")
    r = r / (r[iT] * sT)
    r[np.abs(r) < 1e-9 * np.abs(r).max()] = 0.0  # bearing DOFs do not move: exact zeros, not round-off
    return r


def operating_point(model: Model, params: PowertrainParams, max_iter: int = 20) -> OperatingPoint:
    """Quasi-static operating point with every lash in contact.

    The speeds follow the rigid-body pattern at ``operating_point.vehicle_speed``
    (rad/s at the wheel); the positions are those at which every body accelerates
    with one common rigid-body acceleration under the engine torque at
    ``operating_point.throttle`` and the road load (the paper's "mean engine
    torque" state).

    "Every lash in contact" (the paper's section 3): on the contact branch the
    dead-zone force ``k*(delta -+ lash/2)`` has the slope of a plain spring, so the
    linearisation is that of the model with the lash widths set to zero. The
    operating point carries those parameters (``p``) and the twists of that model.
    """
    n = len(model.coordinates)
    op = params.operating_point
    p = lash_free_parameters(model)
    r = rigid_body_pattern(model)
    qd = r * op.vehicle_speed
    u = model.u0(throttle=op.throttle)
    iT = model.coordinate_of("T")[0]
    z = ca.SX.sym("z", n + 1)  # coordinate positions, then the rigid acceleration
    xdot = model.f(ca.vertcat(z[:n], qd), u, p)
    res = ca.vertcat(xdot[n:] - z[n] * r, z[iT])  # last row: gauge, vehicle angle = 0
    newton = ca.Function("newton_step", [z], [res, ca.jacobian(res, z)])
    zk = np.zeros(n + 1)
    for _ in range(max_iter):  # the residual is affine in z: one step, a second to confirm
        rk, J = (np.asarray(v) for v in newton(zk))
        step = np.linalg.solve(J, rk.ravel())
        zk -= step
        if np.max(np.abs(step)) <= 1e-12 * (1.0 + np.max(np.abs(zk))):
            break
    else:
        raise SolverError(f"operating point of model {model.name!r} did not converge in {max_iter} iterations")
    return OperatingPoint(np.concatenate([zk[:n], qd]), u, float(zk[n]), p)


def output_map(model: Model, params: PowertrainParams) -> tuple[list[str], np.ndarray]:
    """Output names and the matrix ``C`` mapping the state to them.

    Outputs: each propshaft element speed ``omega_SH<i>`` and the wheel speed
    ``omega_T`` [rad/s].
    """
    bodies = [*propshaft_bodies(params), "T"]
    C = np.zeros((len(bodies), model.nx))
    n = len(model.coordinates)
    for row, b in enumerate(bodies):
        i, s = model.coordinate_of(b)
        C[row, n + i] = s
    return [f"omega_{b}" for b in bodies], C


def jacobians(model: Model, x: np.ndarray, u: np.ndarray, p: np.ndarray | None = None):
    """Exact ``A = df/dx`` and ``B = df/du`` at ``(x, u, p)`` from CasADi."""
    p = model.p0 if p is None else p
    fn = ca.Function("AB", [model.x_sym, model.u_sym, model.p_sym],
                     [ca.jacobian(model.xdot_expr, model.x_sym), ca.jacobian(model.xdot_expr, model.u_sym)])
    A, B = fn(x, u, p)
    return np.asarray(A), np.asarray(B)


def linearize(model: Model, params: PowertrainParams, op: OperatingPoint | None = None) -> control.StateSpace:
    """Linearise about the operating point into a named ``control.StateSpace``."""
    import control  # python-control and scipy.signal take most of a second to import; simulations need neither

    op = operating_point(model, params) if op is None else op
    A, B = jacobians(model, op.x, op.u, op.p)
    names, C = output_map(model, params)
    return control.ss(A, B, C, np.zeros((C.shape[0], model.nu)), states=model.state_names,
                      inputs=model.input_names, outputs=names, name=f"{model.name}:{model.variant}")


def nonlinear_system(model: Model, params: PowertrainParams) -> control.NonlinearIOSystem:
    """The assembled dynamics as a ``control.NonlinearIOSystem`` (exact CasADi ``f``).

    The system parameter ``p`` (a vector in ``model.p_names`` order) defaults to
    the nominal parameters.
    """
    import control

    names, C = output_map(model, params)
    f = model.f

    def updfcn(t, x, u, sys_params):
        return np.asarray(f(x, u, sys_params.get("p", model.p0))).ravel()

    def outfcn(t, x, u, sys_params):
        return C @ x

    return control.nlsys(updfcn, outfcn, states=model.state_names, inputs=model.input_names, outputs=names,
                         name=f"{model.name}:{model.variant}:nonlinear", params={"p": model.p0})


@dataclass
class Mode:
    """One elastic mode of the linearised powertrain."""

    frequency_hz: float  # damped natural frequency Im(lambda)/2pi
    damping_ratio: float  # fraction, -Re(lambda)/|lambda|
    natural_frequency_hz: float  # |lambda|/2pi
    dominant: str  # component group with the largest modal strain energy
    dominant_inertia: str  # body with the largest modal kinetic energy
    strain_energy: dict  # group -> fraction of modal strain energy
    shape: dict  # body -> real amplitude referred to the wheel angle (see _shape_reference), max |.| = 1


@dataclass
class ModalAnalysis:
    model: str
    variant: str
    rigid_body_modes: int
    modes: list
    overdamped_time_constants_s: list

    def to_json(self) -> dict:
        return {
            "model": self.model,
            "variant": self.variant,
            "rigid_body_modes": self.rigid_body_modes,
            "modes": [
                {"frequency_hz": m.frequency_hz, "damping_ratio": m.damping_ratio, "dominant": m.dominant,
                 "dominant_inertia": m.dominant_inertia, "natural_frequency_hz": m.natural_frequency_hz}
                for m in self.modes
            ],
            "overdamped_time_constants_s": self.overdamped_time_constants_s,
        }


def count_rigid_body_modes(model: Model, op: OperatingPoint, rtol: float = 1e-9) -> int:
    """Number of zero eigenvalues of the stiffness part ``-M^-1 K`` at ``op``."""
    K = np.asarray(stiffness_jacobian(model)(op.x, op.u, op.p))
    ev = np.abs(np.linalg.eigvals(K))
    return int(np.sum(ev < rtol * ev.max()))


def elastic_indices(lam: np.ndarray) -> list[int]:
    """Indices of the elastic modes among eigenvalues ``lam``: ``Im > 0``, by ascending frequency.

    An undamped rigid-body mode is a double zero eigenvalue that round-off splits
    into ``+-sqrt(eps)*|lambda|max``; the threshold ``1e-6*|lambda|max`` lies
    above that split and far below any elastic frequency of a powertrain.
    """
    scale = np.max(np.abs(lam))
    return sorted((i for i in range(len(lam)) if lam[i].imag > 1e-6 * scale), key=lambda i: lam[i].imag)


def _shape_reference(model: Model) -> np.ndarray:
    """Per body, the factor that refers its motion to a wheel angle.

    A rotating body's angle is divided by its rigid-body speed ratio to the wheel,
    so that the rigid-body mode is flat. A bearing displacement [m] is first
    turned into the equivalent angle of the gear it carries (``x / r``), then
    referred the same way.
    """
    rigid = rigid_body_pattern(model)
    body_ratio = {b: s * rigid[c] for b, (c, s) in zip(model.body_names, map(model.coordinate_of, model.body_names))}
    refer = dict(body_ratio)
    for comp in model.graph.components:
        for bearing, gear, radius in getattr(comp, "bearing_radii", lambda: [])():
            r = float(ca.Function("radius", [model.p_sym], [radius])(model.p0))
            refer[bearing] = r * body_ratio[gear]
    return np.array([refer[b] for b in model.body_names])


def modal_analysis(model: Model, params: PowertrainParams, op: OperatingPoint | None = None) -> ModalAnalysis:
    """Damped free-vibration analysis in the form of the paper's Table 1.

    Each mode is labelled by the component group holding the largest share of
    its modal strain energy, and by the body with the largest kinetic energy.
    """
    op = operating_point(model, params) if op is None else op
    n = len(model.coordinates)
    A, _ = jacobians(model, op.x, op.u, op.p)
    lam, vec = np.linalg.eig(A)
    idx = elastic_indices(lam)
    # stiffness matrix of each component group: the Hessian of its potential energy
    pot = model.group_potential(model.x_sym, model.p_sym)
    stacked = ca.vertcat(*[ca.hessian(pot[g], model.x_sym[:n])[0] for g in range(len(model.groups))])
    H = np.asarray(ca.Function("group_hessians", [model.x_sym, model.p_sym], [stacked])(op.x, op.p))
    H = H.reshape(len(model.groups), n, n)
    J_body = np.asarray(model.body_inertia(model.p0)).ravel()
    owner = [model.coordinate_of(b) for b in model.body_names]
    refer = _shape_reference(model)
    modes = []
    for i in idx:
        phi = vec[:n, i]
        strain = np.array([0.5 * np.real(np.conj(phi) @ h @ phi) for h in H])
        strain = strain / strain.sum()
        body_amp = np.array([s * phi[c] for c, s in owner])
        kinetic = J_body * np.abs(body_amp) ** 2
        shown = body_amp / refer
        shape = np.real(shown / shown[np.argmax(np.abs(shown))])
        w = abs(lam[i])
        modes.append(Mode(
            frequency_hz=float(lam[i].imag / (2 * np.pi)),
            damping_ratio=float(-lam[i].real / w),
            natural_frequency_hz=float(w / (2 * np.pi)),
            dominant=model.groups[int(np.argmax(strain))],
            dominant_inertia=model.body_names[int(np.argmax(kinetic))],
            strain_energy={g: float(e) for g, e in zip(model.groups, strain)},
            shape=dict(zip(model.body_names, map(float, shape))),
        ))
    scale = np.max(np.abs(lam))
    real = [z.real for z in lam if abs(z.imag) <= 1e-9 * scale and z.real < -1e-9 * scale]
    return ModalAnalysis(model.name, model.variant, count_rigid_body_modes(model, op), modes,
                         sorted(float(-1 / r) for r in real))


def frequency_response(sys: control.StateSpace, inputs: list[str], outputs: list[str],
                       f_hz: np.ndarray | None = None) -> dict:
    """Complex frequency response of ``outputs`` to ``inputs`` over ``f_hz`` (default 1 Hz-10 kHz).

    Returns ``{"f_hz": array, (output, input): complex array}``; the units are
    those of the output per unit input, e.g. (rad/s)/(N m).
    """
    import control

    f_hz = np.logspace(0, 4, 801) if f_hz is None else np.asarray(f_hz, float)
    sub = sys[[sys.output_labels.index(o) for o in outputs], [sys.input_labels.index(i) for i in inputs]]
    H = np.asarray(control.frequency_response(sub, 2 * np.pi * f_hz).complex).reshape(len(outputs), len(inputs), -1)
    out = {"f_hz": f_hz}
    for j, inp in enumerate(inputs):
        for k, o in enumerate(outputs):
            out[(o, inp)] = H[k, j]
    return out


def analyse(params: PowertrainParams, variant: str = "no-backlash"):
    """Build, find the operating point and return ``(model, op, modal analysis)``."""
    model = build(params, variant)
    op = operating_point(model, params)
    return model, op, modal_analysis(model, params, op)
