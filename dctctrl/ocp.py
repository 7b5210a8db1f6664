"""Optimal line-pressure profiles: a multi-phase optimal control problem over the stage table.

The problem (BRIEF section 5): choose the line-pressure command ``p_L(t)``
that minimises the post-lockup propshaft clonk subject to an engagement time
``<= T`` (or the engagement time subject to a clonk bound, or a weighted sum).

* **Control.** ``p_L`` is piecewise linear on a uniform grid of knots
  (:class:`dctctrl.profiles.PiecewiseLinear`), each knot within ``[0,
  actuator.p_max]`` and every slope within ``actuator.p_rate_max``.
* **Phases.** The stages of :mod:`dctctrl.stages` up to lock-up. Each phase ends
  where its guard crosses zero (located by the simulator), its duration is free
  (a function of the control), and the transition follows the stage layer's
  ``reset`` and ``transfer``. There is no second copy of the synchronizer logic:
  the phases are the simulator's own stages.
* **Cost.** The clonk of the state just after the lock-up transfer, as the
  Gramian quadratic form of :mod:`dctctrl.gramian` (no backlash: exact, the engaged
  model being linear).
* **Transcription** (an object passed in, rockit's style): :class:`HybridShooting`,
  shooting through the phases on CVODES. Its derivatives are exact: forward
  sensitivities of every phase in the direction of every knot, carried across each
  event by the implicit-function rule for the event time (``g(x(t*)) = 0``) and the
  Jacobians of ``reset`` and ``transfer``. IPOPT (bundled with CasADi) solves the NLP.

The phase sequence is the one the shooting runs through. The warm start fixes the
sequence the OCP starts from; an iterate that runs through a different sequence is
a nonsmooth point of the NLP, and :func:`verify` reports an optimum whose sequence
differs from its warm start's (``sequence_changed``).

Why shooting and not collocation: a Radau collocation of the 36-state stage models
(stiff hydraulics, 5 kHz driveline modes, a regularised chamfer friction with an
eigenvalue near 1e8 1/s) needs steps of about 30 us; at even 125 us the NLP had 47,000
variables, IPOPT's factorisations took 4-8 s per iteration and 40 iterations did not
converge (measured on the reference model). The shooting has one variable per knot.

Units: SI throughout (Pa, s, rad/s).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import sys
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from dctctrl import measures, metrics, profiles
from dctctrl.errors import InputError, SolverError
from dctctrl.gramian import ClonkGramian, clonk_gramian
from dctctrl.params import PowertrainParams
from dctctrl.simulate import Options, Result, Simulator
from dctctrl.stages import FINAL_STAGE, StageTable

#: Scale of the knot pressures in the NLP [Pa].
P_SCALE = 1e7


# --------------------------------------------------------------------- objective
@dataclass(frozen=True)
class Objective:
    """What the OCP minimises, and its bounds.

    Attributes
    ----------
    kind : {"clonk", "time", "weighted"}
        ``clonk``: the post-lockup clonk subject to engagement time <= ``max_time_s``;
        ``time``: the engagement time subject to clonk <= ``max_clonk_rad_s``;
        ``weighted``: clonk [rad/s] + ``weight`` [rad/s per s] x engagement time [s].
    max_time_s : float or None
        [s]
    max_clonk_rad_s : float or None
        [rad/s]
    weight : float
        [rad/s per s]
    max_second_bump : float or None
        Optional bound on the second-bump ratio [-]: the peak sleeve axial force in dog
        indexing at most this times the peak in blocking (:func:`dctctrl.measures.second_bump_ratio`;
        the industry's target is 1/3).
    max_sleeve_force_n : float or None
        Optional bound on the peak sleeve axial force from the command to lock-up [N].
    """

    kind: str = "clonk"
    max_time_s: float | None = None
    max_clonk_rad_s: float | None = None
    weight: float = 0.0
    max_second_bump: float | None = None
    max_sleeve_force_n: float | None = None

    def __post_init__(self):
        if self.kind not in ("clonk", "time", "weighted"):
            raise InputError(f"objective kind must be clonk, time or weighted, got {self.kind!r}")
        need = {"clonk": "max_time_s", "time": "max_clonk_rad_s"}.get(self.kind)
        if need and not (isinstance(getattr(self, need), (int, float)) and getattr(self, need) > 0):
            raise InputError(f"objective {self.kind!r} needs {need} > 0, got {getattr(self, need)!r}")
        for name in ("max_second_bump", "max_sleeve_force_n"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"objective bound {name} must be a finite number > 0, got {v!r}")

    @property
    def force_bounds(self) -> bool:
        """Whether the objective bounds the sleeve force (second-bump ratio or peak)."""
        return self.max_second_bump is not None or self.max_sleeve_force_n is not None

    def force_excess_n(self, forces: dict | None) -> list:
        """``[(name, excess [N])]`` of each force bound, positive where it is violated.

        ``forces`` maps :data:`FORCE_WINDOWS` names to their :class:`_Peak` (:func:`force_peaks`).
        The second bump reads ``F_dog - r F_blocking`` (no excess without both stages).
        """
        out = []
        if self.max_second_bump is not None:
            f_b, f_d = (forces or {}).get("blocking"), (forces or {}).get("dog_indexing")
            out.append(("second_bump", 0.0 if f_b is None or f_d is None
                        else f_d.value_n - self.max_second_bump * f_b.value_n))
        if self.max_sleeve_force_n is not None:
            f = (forces or {}).get("engagement")
            out.append(("sleeve_force", 0.0 if f is None else f.value_n - self.max_sleeve_force_n))
        return out

    def meets_force_bounds(self, forces: dict | None) -> bool:
        """Whether every sleeve-force bound holds within :data:`FORCE_TOL_N` (True without bounds)."""
        return all(e <= FORCE_TOL_N for _, e in self.force_excess_n(forces))


# ----------------------------------------------------------------- transcription
@dataclass(frozen=True)
class HybridShooting:
    """Shooting through the phases on CVODES, with exact forward sensitivities.

    Attributes
    ----------
    knots : int
        Knots of the piecewise-linear line pressure (the NLP's variables).
    span : float
        The knots cover ``span x`` the time bound; the last value is held after them.
    rtol, atol : float
        CVODES tolerances of the sensitivities (the events and states themselves come from
        the simulator at its own tolerances). At 1e-4 the gradient is within 0.11% of its
        value at 1e-8 and takes 0.35x the time (0.97 against 2.80 s at 20 knots); the
        trust region only needs the model to predict the direction of descent.
    """

    knots: int = 20
    span: float = 1.15
    rtol: float = 1e-4
    atol: float = 1e-6

    def times(self, horizon_s: float) -> np.ndarray:
        """Knot times [s] for a time bound ``horizon_s``."""
        return np.linspace(0.0, self.span * horizon_s, self.knots)


def _profile(times: np.ndarray, pressures: np.ndarray, source: str = "<optimum>") -> profiles.PiecewiseLinear:
    return profiles.piecewise_linear([float(t) for t in times], [float(p) for p in pressures], source=source)


class _PhaseSensitivity:
    """One stage's ODE on ``[t0, t0 + H]`` and its forward sensitivities in ``n`` directions.

    ``advance(x0, p, q, t0, H, dx0, dp, dq, dt0) -> (xf, dxf)``: the state after ``H``
    and its derivative for the seeds (state, stage parameter vector, profile values,
    start time), one column per direction; ``H`` is held fixed.
    """

    def __init__(self, stage, profile: profiles.Profile, throttle: float, n: int, rtol: float, atol: float):
        m = stage.model
        tau, t0, H = ca.SX.sym("tau"), ca.SX.sym("t0"), ca.SX.sym("H")
        q = ca.SX.sym("q", profile.n_values)
        u = ca.vertcat(*[{"throttle": throttle, "T_e": 0.0, "p_L": profile.expr(t0 + tau * H, q)}[k]
                         for k in m.input_names])
        ode = H * ca.substitute(m.xdot_expr, m.u_sym, u)
        par = ca.vertcat(m.p_sym, q, t0, H)
        F = ca.integrator(f"shoot_{stage.name}", "cvodes", {"x": m.x_sym, "p": par, "t": tau, "ode": ode}, 0.0, 1.0,
                          {"abstol": atol, "reltol": rtol, "max_num_steps": 100000})
        X0, P = ca.MX.sym("x0", m.nx), ca.MX.sym("p", par.shape[0])
        S0, SP = ca.MX.sym("dx0", m.nx, n), ca.MX.sym("dp", par.shape[0], n)
        xf = F(x0=X0, p=P)["xf"]
        dxf = ca.jtimes(xf, ca.vertcat(X0, P), ca.vertcat(S0, SP))
        self.F = ca.Function(f"sens_{stage.name}", [X0, P, S0, SP], [xf, dxf])
        self.nominal = ca.Function(f"nom_{stage.name}", [X0, P], [xf])
        self.np = m.p_sym.shape[0]


@contextlib.contextmanager
def _native_stderr_muted():
    """Silence what CVODES and CasADi write to file descriptor 2 when a sensitivity run fails (a dump of
    every input): the failure is retried or reported in one line instead."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


# ----------------------------------------------------------------------- problem
@dataclass
class Solution:
    """An optimum (or the last iterate) of the OCP.

    Attributes
    ----------
    profile : PiecewiseLinear
        The optimal line-pressure command.
    engagement_time_s, clonk_max_rad_s : float
        Predicted by the OCP (the shooting's lock-up time; the Gramian's clonk).
    clonk_elements_rad_s : list of float
        Predicted clonk of every propshaft element [rad/s].
    sequence : list of (stage, guard)
        The phases the optimum runs through.
    success : bool
        IPOPT's verdict.
    status : str
    iterations : int
    solve_time_s : float
        Wall time of the solve [s] (in :func:`front`: of the bound's scan and every start).
    objective : Objective
        What was solved.
    """

    profile: profiles.PiecewiseLinear
    engagement_time_s: float
    clonk_max_rad_s: float
    clonk_elements_rad_s: list
    sequence: list
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    objective: Objective | None = None


@dataclass
class _Shot:
    """One shooting of the phases for a knot vector: the lock-up time, clonk^2 per element and derivatives."""

    t_lock: float
    clonk_sq: np.ndarray  # (k,) [(rad/s)^2]
    sequence: list
    d_t_lock: np.ndarray | None = None  # (n,) [s per unit of scaled knot]
    d_clonk_sq: np.ndarray | None = None  # (k, n)
    z: np.ndarray | None = field(default=None, repr=False)  # [dx; dp; 1] of the Gramian at lock-up
    dz: np.ndarray | None = field(default=None, repr=False)  # (nz, n)
    result: Result | None = field(default=None, repr=False)  # the simulation, for the sensitivities
    forces: dict | None = None  # FORCE_WINDOWS name -> _Peak
    d_forces: dict | None = None  # FORCE_WINDOWS name -> (n,) [N per unit of scaled knot]


#: Windows of the sleeve-force bounds: name -> the stages whose span (:func:`dctctrl.metrics.stage_window`)
#: it covers; ``None``: the whole engagement, from the command to lock-up.
FORCE_WINDOWS = {"blocking": ("blocking",), "dog_indexing": ("dog_indexing",), "engagement": None}


@dataclass(frozen=True)
class _Peak:
    """The peak ``|F_axial|`` of one window: its value [N], the sign of ``F_axial`` there, its sample time [s]."""

    value_n: float
    sign: float
    t_s: float


def force_peaks(res: Result) -> dict:
    """The peak sleeve axial force of every :data:`FORCE_WINDOWS` window of ``res`` that took time.

    Peaks over the recorded samples, which include the states at every event, so the
    values are those :func:`dctctrl.measures.second_bump_ratio` divides.
    """
    t, F = res.t, np.asarray(res.signals["F_axial"])
    took_time = {s["name"] for s in res.stages if s["end_s"] > s["start_s"]}
    out = {}
    for name, stages in FORCE_WINDOWS.items():
        if stages is None:
            a, b = 0.0, res.lockup["t_s"]
        elif all(st in took_time for st in stages):
            a, b = metrics.stage_window(res.stages, *stages)
        else:
            continue
        idx = np.flatnonzero((t >= a) & (t <= b))
        i = idx[np.argmax(np.abs(F[idx]))]
        out[name] = _Peak(float(abs(F[i])), float(np.sign(F[i]) or 1.0), float(t[i]))
    return out


class EngagementOCP:
    """The line-pressure OCP of one parameter set (no backlash).

    Parameters
    ----------
    params : PowertrainParams
    horizon_s : float
        The time bound the knot grid is laid out for [s] (``transcription.times``).
    transcription : HybridShooting
    chamfer : +1 or -1
        The chamfer alignment of the engagement.
    options : dctctrl.simulate.Options
        Of the simulator that locates the events (its post-lockup window is cut to
        the transfer: the cost is the Gramian's).
    """

    variant = "no-backlash"

    def __init__(self, params: PowertrainParams, horizon_s: float, transcription: HybridShooting | None = None,
                 chamfer: int = +1, options: Options | None = None):
        if not (isinstance(horizon_s, (int, float)) and horizon_s > 0):
            raise InputError(f"horizon_s must be a time > 0 s, got {horizon_s!r}")
        a = params.actuator
        if (a.regulator_gain, a.regulator_offset, a.command_delay) != (1.0, 0.0, 0.0):
            # the phases' sensitivities take p_L as the profile itself: design on the ideal device
            raise InputError(f"{params.source}: the optimiser designs for the ideal regulator and timing "
                             "(actuator.regulator_gain = 1, regulator_offset = 0, command_delay = 0); judge the "
                             "optimum over their spread with dctctrl spread")
        self.params, self.chamfer = params, chamfer
        self.tc = transcription or HybridShooting()
        self.times = self.tc.times(horizon_s)
        self.p_max = params.actuator.p_max
        self.p_rate_max = params.actuator.p_rate_max
        base = options or Options()
        self.options = Options(**{**base.__dict__, "post_lockup": 1e-6})
        flat = _profile(self.times, np.full(self.tc.knots, 0.5 * self.p_max))
        self.sim = Simulator(params, flat, self.variant, self.options)
        self.table: StageTable = self.sim.table
        self.n = self.tc.knots
        # profile values q(P): starts fixed, pressures P, slopes from neighbouring knots
        P = ca.MX.sym("P", self.n)
        self._q = ca.Function("q", [P], [self._q_expr(P)])
        self._dq = np.asarray(ca.Function("dq", [P], [ca.jacobian(self._q_expr(P), P)])(np.zeros(self.n)))
        throttle = params.operating_point.throttle
        self._sens = {name: _PhaseSensitivity(st, flat, throttle, self.n, self.tc.rtol, self.tc.atol)
                      for name, st in self.table.stages.items() if name != FINAL_STAGE}
        self._sens_args = (flat, throttle)
        self._sens_tight: dict = {}  # built when CVODES fails at the transcription's tolerances
        self._jac = {}
        self._force_fns: dict = {}
        self._cache: dict = {}
        self._stage_index = [i for i, name in enumerate(self.table.p_names) if name.startswith("stage.")]
        self.gramian: ClonkGramian | None = None

    def _q_expr(self, P):
        dt = np.diff(self.times)
        slopes = ca.vertcat((P[1:] - P[:-1]) * P_SCALE / dt, 0.0)
        return ca.vertcat(ca.DM(self.times), P * P_SCALE, slopes)

    def profile(self, P: np.ndarray) -> profiles.PiecewiseLinear:
        """The line-pressure profile of the scaled knots ``P`` (clipped to ``[0, p_max]``: IPOPT may step a
        rounding outside its bounds)."""
        return _profile(self.times, np.clip(np.asarray(P, float) * P_SCALE, 0.0, self.p_max))

    # ------------------------------------------------------------ shooting
    def run(self, P: np.ndarray) -> Result:
        """The simulator's engagement (to just after lock-up) for the scaled knots ``P``."""
        return self.sim.run(self.chamfer, profile=self.profile(P))

    def _gramian(self, res: Result) -> ClonkGramian:
        if self.gramian is None:
            lock = res.transitions[-1]
            engaged = self.table.stages[FINAL_STAGE].model
            self.gramian = clonk_gramian(engaged, lock["p_next"], lock["x_next"], lock["u"], res.propshaft,
                                         res.rigid_ratios, p_index=self._stage_index)
        return self.gramian

    def _edge_jacobians(self, source: str, guard: str):
        """Jacobians of the edge's reset and transfer, and of the source's guard and dynamics."""
        key = (source, guard)
        if key not in self._jac:
            st = self.table.stages[source]
            m, edge = st.model, self.table.edges[key]
            x, u, p = ca.MX.sym("x", m.nx), ca.MX.sym("u", m.nu), ca.MX.sym("p", len(self.table.p_names))
            pn = edge.reset(x, u, p)
            pn_s = ca.MX.sym("pn", pn.shape[0])  # the transfer's own argument, evaluated at pn
            gi = [g.name for g in st.guards].index(guard)
            g = st.g(x, u, p)[gi]
            f = m.f(x, u, p)
            xt = edge.transfer(x, p, pn_s)
            outs = [ca.jacobian(pn, x), ca.jacobian(pn, u), ca.jacobian(pn, p), ca.jacobian(xt, x), ca.jacobian(xt, p),
                    ca.jacobian(xt, pn_s), ca.jacobian(g, x), ca.jacobian(g, u), ca.jacobian(g, p), f]
            outs = [ca.substitute(o, pn_s, pn) for o in outs]
            self._jac[key] = ca.Function(f"edge_{source}_{gi}", [x, u, p], outs)
        return self._jac[key]

    def _f(self, stage: str, x, u, p) -> np.ndarray:
        return np.asarray(self.table.stages[stage].model.f(x, u, p)).ravel()

    def _force(self, stage: str, x, u, p, dx, du, dp) -> tuple[float, np.ndarray]:
        """``F_axial`` of ``stage`` at ``(x, u, p)`` [N] and its derivative for the seeds ``dx, du, dp``."""
        if stage not in self._force_fns:
            st = self.table.stages[stage]
            m = st.model
            F = st.output_expr[st.output_names.index("F_axial")]
            self._force_fns[stage] = ca.Function(f"force_{stage}", [m.x_sym, m.u_sym, m.p_sym],
                                                 [F, ca.jacobian(F, m.x_sym), ca.jacobian(F, m.u_sym),
                                                  ca.jacobian(F, m.p_sym)])
        F, F_x, F_u, F_p = (np.asarray(v) for v in self._force_fns[stage](x, u, p))
        return float(F.ravel()[0]), (F_x @ dx + F_u @ du + F_p @ dp).ravel()

    def shoot(self, P: np.ndarray, derivatives: bool = True, forces: bool = False) -> _Shot:
        """Shoot the phases for the scaled knots ``P``: lock-up time and clonk^2, and their derivatives.

        One simulation per knot vector: IPOPT asks for the values and then the Jacobian at
        the same point, and the sensitivities reuse the run kept with the values. The
        sleeve-force peaks (:func:`force_peaks`) come with every shot; ``forces`` adds
        their derivatives to the others.
        """
        key = np.asarray(P, float).tobytes()
        shot = self._cache.get(key)
        if shot is None:
            res = self.run(P)
            G = self._gramian(res)
            tr = res.transitions
            z = G.z(tr[-1]["x_next"], tr[-1]["p_next"])
            csq = np.einsum("i,kij,j->k", z, G.W, z) / G.window
            shot = _Shot(tr[-1]["t_s"], csq, [(e["source"], e["guard"]) for e in tr], z=z, result=res,
                         forces=force_peaks(res))
            if len(self._cache) > 16:
                self._cache.clear()
            self._cache[key] = shot
        if derivatives and (shot.d_t_lock is None or (forces and shot.d_forces is None)):
            G = self.gramian
            probes = sorted({pk.t_s for pk in shot.forces.values()}) if forces else []
            dx_lock, dp_lock, dt_lock, found = self._sensitivities(P, shot.result, probes)
            dz = np.vstack([dx_lock, dp_lock[self._stage_index], np.zeros((1, self.n))])
            shot.d_t_lock, shot.dz = dt_lock, dz
            shot.d_clonk_sq = 2.0 * np.einsum("i,kij,jn->kn", shot.z, G.W, dz) / G.window
            if forces:
                # at an event time several states share the sample time (before and after each transition):
                # the derivative is that of the one whose force is the sample's
                none = [(0.0, np.zeros(self.n))]  # a window without force: nothing to move
                shot.d_forces = {name: pk.sign * min(found[pk.t_s] or none,
                                                     key=lambda c: abs(abs(c[0]) - pk.value_n))[1]
                                 for name, pk in shot.forces.items()}
        return shot

    def _advance(self, stage: str, t0: float, args) -> tuple[np.ndarray, np.ndarray]:
        """One phase's end state and sensitivities; at 100x tighter tolerances where CVODES fails at the
        transcription's."""
        try:
            with _native_stderr_muted():
                return tuple(np.asarray(v) for v in self._sens[stage].F(*args))
        except RuntimeError:
            pass
        if stage not in self._sens_tight:
            self._sens_tight[stage] = _PhaseSensitivity(self.table.stages[stage], *self._sens_args, self.n,
                                                        1e-2 * self.tc.rtol, 1e-2 * self.tc.atol)
        try:
            with _native_stderr_muted():
                return tuple(np.asarray(v) for v in self._sens_tight[stage].F(*args))
        except RuntimeError:
            raise SolverError(f"the sensitivities of stage {stage} (from t = {t0:.6f} s) failed in CVODES at "
                              f"rtol {self.tc.rtol:g} and {1e-2 * self.tc.rtol:g}; try another warm start or "
                              "--knots") from None

    def _sensitivities(self, P: np.ndarray, res: Result, probes=()) -> tuple:
        """d(state after lock-up)/dP (nx, n), d(its parameter vector)/dP, d(lock-up time)/dP (n,), and the
        sleeve force at the ``probes`` times.

        The last is ``{t: [(F_axial [N], dF/dP (n,)), ...]}``: inside a phase the force at that
        sample (which moves with the phase start unless a knot lies between), from the phase's
        sensitivities integrated to it; at an event time the force before and after each
        transition there, with the event time moving.
        """
        q = np.asarray(self._q(P)).ravel()
        found = {t: [] for t in probes}
        prof = self.profile(P)
        n = self.n
        dq = self._dq  # (nq, n)
        st0 = self.table.initial
        x = self.sim.initial_state()
        p = self.table.initial_parameters(self.chamfer)
        dx, dp, dt = np.zeros((x.size, n)), np.zeros((p.size, n)), np.zeros(n)  # the initial state does not move
        t0, stage = 0.0, st0
        for e in res.transitions:
            H = e["t_s"] - t0
            iu = self.table.stages[stage].model.input_names.index("p_L")
            for tp in probes:
                if t0 < tp < e["t_s"]:
                    # a sample inside the phase: the output grid restarts at every event and at every knot, so
                    # the sample sits a fixed delay after the phase start (and moves with it, as the transient
                    # it samples does) unless a knot came in between (then at a fixed time)
                    fixed = bool(np.any((self.times > t0) & (self.times <= tp)))
                    dt_p = np.zeros(n) if fixed else dt
                    par = np.concatenate([p, q, [t0, tp - t0]])
                    seed = np.vstack([dp, dq, dt[None, :], (dt_p - dt)[None, :]])
                    x_p, dx_p = self._advance(stage, t0, (x, par, dx, seed))
                    du_p = np.zeros((e["u"].size, n))
                    du_p[iu] = _hat_weights(self.times, tp) * P_SCALE + _slope(prof, tp) * dt_p
                    found[tp].append(self._force(stage, x_p, self.sim.stages[stage].inputs(tp, q, p), p, dx_p, du_p, dp))
            if H > 0:
                par = np.concatenate([p, q, [t0, H]])
                seed = np.vstack([dp, dq, dt[None, :], np.zeros((1, n))])
                dx = self._advance(stage, t0, (x, par, dx, seed))[1]
            x_end, u = e["x"], e["u"]
            (R_x, R_u, R_p, T_x, T_p, T_pn, g_x, g_u, g_p, f_end) = (np.asarray(v) for v in
                                                                      self._edge_jacobians(stage, e["guard"])(x_end, u, p))
            # d p_L at the event: knot weights at the event time (du/dP), slope in time (du/dt)
            slope = _slope(prof, e["t_s"])
            du_P = np.zeros((u.size, n))
            du_P[iu] = _hat_weights(self.times, e["t_s"]) * P_SCALE
            du_t = np.zeros(u.size)
            du_t[iu] = slope
            if H > 0:
                # the event time moves so that the guard stays zero: g_x (dx + f dH) + g_u (du) + g_p dp = 0
                num = g_x @ dx + g_u @ (du_P + np.outer(du_t, dt)) + g_p @ dp
                den = float((g_x @ f_end.ravel() + g_u @ du_t)[0])
                if abs(den) < 1e-300:
                    raise SolverError(f"the guard {e['guard']!r} of {stage} crosses zero tangentially at "
                                      f"t = {e['t_s']:.6f} s: its event time has no derivative; try another warm start")
                dH = -num.ravel() / den
                dx = dx + np.outer(f_end.ravel(), dH)
                dt = dt + dH
            du = du_P + np.outer(du_t, dt)
            dp_next = R_x @ dx + R_u @ du + R_p @ dp
            dx_next = T_x @ dx + T_p @ dp + T_pn @ dp_next
            if e["t_s"] in found:
                found[e["t_s"]] += [self._force(stage, x_end, u, p, dx, du, dp),
                                    self._force(e["target"], e["x_next"], u, e["p_next"], dx_next, du, dp_next)]
            x, p, t0, stage, dx, dp = e["x_next"], e["p_next"], e["t_s"], e["target"], dx_next, dp_next
        return dx, dp, dt, found

    # ------------------------------------------------------------------ solve
    def solve(self, objective: Objective, warm: np.ndarray | profiles.Profile, verbose: bool = False,
              max_iter: int = 40, progress=None, method: str = "trust-region") -> Solution:
        """Solve the OCP for ``objective`` from the warm start ``warm`` (scaled knots or a profile).

        Parameters
        ----------
        method : {"trust-region", "ipopt"}
            ``trust-region`` (default): :func:`trust_region`, a Gauss-Newton SQP that only
            accepts steps the simulator confirms. ``ipopt``: IPOPT with a limited-memory
            Hessian on the same shooting, which wanders on this nonsmooth NLP (measured
            in ``docs/optimize.md``).
        progress : callable, optional
            ``progress(iteration, shot)``, called after every evaluation with derivatives.
        """
        if method not in ("trust-region", "ipopt"):
            raise InputError(f"method must be trust-region or ipopt, got {method!r}")
        if method == "ipopt" and objective.force_bounds:
            raise InputError("the sleeve-force bounds are solved by the trust region only (method='trust-region')")
        P0 = (np.array([warm.value(t) for t in self.times]) / P_SCALE if isinstance(warm, profiles.Profile)
              else np.asarray(warm, float))
        P0 = np.clip(P0, 0.0, self.p_max / P_SCALE)
        warm_shot = self.shoot(P0)
        self.warm_sequence = warm_shot.sequence
        if method == "trust-region":
            t0 = time.perf_counter()
            tr = trust_region(self, objective, P0, max_iter, progress, verbose)
            return self._solution(tr.P, tr.converged, tr.status, tr.iterations, time.perf_counter() - t0, objective)
        cb = _ShootingCallback(self, progress, _feasibility(objective))
        cb.offer(P0, warm_shot)
        Pv = ca.MX.sym("P", self.n)
        y = cb(Pv)  # [t_lock, clonk^2 per element]
        k = warm_shot.clonk_sq.size
        c = ca.MX.sym("c")  # epigraph of max clonk^2 [(rad/s)^2]
        dtk = np.diff(self.times)
        rate = (Pv[1:] - Pv[:-1]) * P_SCALE / dtk / self.p_rate_max  # within [-1, 1]
        g = [y[1:] - c, rate]
        lbg = [np.full(k, -np.inf), -np.ones(self.n - 1)]
        ubg = [np.zeros(k), np.ones(self.n - 1)]
        T_SCALE = 1e-2
        if objective.kind == "clonk":
            f = c
            g.append((y[0] - objective.max_time_s) / T_SCALE)
            lbg.append([-np.inf]), ubg.append([0.0])
        elif objective.kind == "time":
            f = y[0] / T_SCALE
            g.append(c - objective.max_clonk_rad_s ** 2)
            lbg.append([-np.inf]), ubg.append([0.0])
        else:
            f = ca.sqrt(c + 1e-12) + objective.weight * y[0]
        opts = {"ipopt.max_iter": max_iter, "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4,
                "ipopt.acceptable_iter": 5, "ipopt.hessian_approximation": "limited-memory",
                "ipopt.limited_memory_max_history": 20,
                "ipopt.print_level": 5 if verbose else 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.mu_strategy": "adaptive"}
        solver = ca.nlpsol("ocp", "ipopt", {"x": ca.vertcat(Pv, c), "f": f, "g": ca.vertcat(*g)}, opts)
        x0 = np.append(P0, max(warm_shot.clonk_sq.max(), 1e-8))
        lbx = np.append(np.zeros(self.n), 0.0)
        ubx = np.append(np.full(self.n, self.p_max / P_SCALE), np.inf)
        t0 = time.perf_counter()
        sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=np.concatenate([np.ravel(v) for v in lbg]),
                     ubg=np.concatenate([np.ravel(v) for v in ubg]))
        wall = time.perf_counter() - t0
        stats = solver.stats()
        Popt = np.clip(np.asarray(sol["x"]).ravel()[: self.n], 0.0, self.p_max / P_SCALE)
        shot = self.shoot(Popt, derivatives=False)
        cb.offer(Popt, shot)
        if cb.best is not None:  # the best iterate within the bound, which is IPOPT's own when it converged
            Popt = cb.best[1]
        return self._solution(Popt, bool(stats["success"]), str(stats["return_status"]),
                              int(stats.get("iter_count", 0)), wall, objective)

    def _solution(self, P, success, status, iterations, wall, objective) -> Solution:
        shot = self.shoot(P, derivatives=False)
        el = np.sqrt(np.maximum(shot.clonk_sq, 0.0))
        return Solution(self.profile(P), shot.t_lock, float(el.max()), el.tolist(), shot.sequence, success, status,
                        iterations, wall, objective)

    def model(self, shot: _Shot, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """The Gauss-Newton model at ``shot`` of a step ``d`` of the scaled knots.

        Returns
        -------
        clonk_sq : (k,) ndarray
            ``(z + dz d)' W_k (z + dz d) / window``: exact for the linear engaged model
            once the lock-up state is linear in ``d`` [(rad/s)^2].
        d_clonk_sq : (k, n) ndarray
            Its derivative in ``d``.
        t_lock : float
            ``t + dt d`` [s].
        """
        G = self.gramian
        zl = shot.z + shot.dz @ d
        Wz = np.einsum("kij,j->ki", G.W, zl) / G.window
        return Wz @ zl, 2.0 * Wz @ shot.dz, shot.t_lock + shot.d_t_lock @ d


#: Exact penalties of the trust region's merit: clonk^2 [(rad/s)^2] per ms of engagement time beyond the
#: bound, and ms per (rad/s)^2 of clonk^2 beyond the bound. Both exceed the front's trade-off
#: (about 0.04 rad/s per ms, i.e. 0.02 (rad/s)^2 per ms at 0.25 rad/s) by far.
TIME_PENALTY, CLONK_PENALTY = 1.0, 1e3
#: Exact penalty of a sleeve-force bound's excess, in the merit's units per :data:`FORCE_SCALE_N` (large
#: against the clonk^2 a kN of force trades for on the front).
FORCE_PENALTY, FORCE_SCALE_N = 10.0, 1e3
#: Excess of a sleeve-force bound [N] that an optimum may keep (the force's event-located samples).
FORCE_TOL_N = 1.0
#: Trust-region radii in scaled knot units (P_SCALE = 10 MPa): start 0.5 MPa, largest 5 MPa; the solve
#: stops below 10 kPa, where the simulator's event location makes the merit rough.
RADIUS_START, RADIUS_MAX, RADIUS_MIN = 0.05, 0.5, 1e-3


@dataclass
class TrustRegionResult:
    """The outcome of :func:`trust_region`: the accepted knots and why it stopped."""

    P: np.ndarray
    iterations: int
    converged: bool
    status: str


def _merit(objective: Objective, clonk_sq: float, t_lock: float, force_excess=()) -> float:
    """The exact-penalty merit of an iterate (or of the model) for ``objective``.

    ``force_excess``: the excess [N] of each sleeve-force bound (:meth:`Objective.force_excess_n`).
    """
    forces = FORCE_PENALTY * sum(max(0.0, e) for e in force_excess) / FORCE_SCALE_N
    if objective.kind == "clonk":
        return clonk_sq + TIME_PENALTY * 1e3 * max(0.0, t_lock - objective.max_time_s) + forces
    if objective.kind == "time":
        return 1e3 * t_lock + CLONK_PENALTY * max(0.0, clonk_sq - objective.max_clonk_rad_s ** 2) + forces
    return math.sqrt(max(clonk_sq, 0.0)) + objective.weight * t_lock + forces


def _force_rows(objective: Objective, shot: _Shot) -> list:
    """``[(excess [N], its derivative (n,))]`` of each sleeve-force bound at ``shot`` (with ``d_forces``)."""
    rows = []
    for name, excess in objective.force_excess_n(shot.forces):
        d = shot.d_forces
        if name == "second_bump":
            grad = (d["dog_indexing"] - objective.max_second_bump * d["blocking"]
                    if "blocking" in d and "dog_indexing" in d else np.zeros_like(shot.d_t_lock))
        else:
            grad = d.get("engagement", np.zeros_like(shot.d_t_lock))
        rows.append((excess, grad))
    return rows


def _shot_merit(objective: Objective, shot: _Shot) -> float:
    return _merit(objective, float(shot.clonk_sq.max()), shot.t_lock,
                  [e for _, e in objective.force_excess_n(shot.forces)])


def _subproblem(ocp: EngagementOCP, objective: Objective, shot: _Shot, P: np.ndarray, radius: float):
    """The trust-region step: minimise the Gauss-Newton model of the merit within the box ``|d| <= radius``.

    Variables ``[d, a, s, f]``: the knot step, an epigraph of the largest clonk^2, a
    penalty slack, and one slack per sleeve-force bound (its linearised excess in
    :data:`FORCE_SCALE_N`). SLSQP solves it (a small, dense QCQP with convex quadratic
    constraints; IPOPT stalls on it, measured). Returns the step and the model's merit of it.
    """
    n, k, pmax = ocp.n, shot.clonk_sq.size, ocp.p_max / P_SCALE
    rows = _force_rows(objective, shot)
    m = len(rows)
    C = np.array([c for c, _ in rows]) / FORCE_SCALE_N
    Gf = np.array([g for _, g in rows]).reshape(m, n) / FORCE_SCALE_N
    D = (np.eye(n, k=1) - np.eye(n))[:-1] * P_SCALE / np.diff(ocp.times)[:, None] / ocp.p_rate_max
    DP = D @ P
    kind = objective.kind

    def f(x):
        d, a, s = x[:n], x[n], x[n + 1]
        t = shot.t_lock + shot.d_t_lock @ d
        forces = FORCE_PENALTY * np.sum(x[n + 2:])
        if kind == "clonk":
            return a + TIME_PENALTY * s + forces
        if kind == "time":
            return 1e3 * t + CLONK_PENALTY * s + forces
        return math.sqrt(max(a, 1e-12)) + objective.weight * t + forces

    def f_x(x):
        g = np.zeros(n + 2 + m)
        g[n + 2:] = FORCE_PENALTY
        if kind == "clonk":
            g[n], g[n + 1] = 1.0, TIME_PENALTY
        elif kind == "time":
            g[:n], g[n + 1] = 1e3 * shot.d_t_lock, CLONK_PENALTY
        else:
            g[:n], g[n] = objective.weight * shot.d_t_lock, 0.5 / math.sqrt(max(x[n], 1e-12))
        return g

    def epigraph(x):
        return x[n] - ocp.model(shot, x[:n])[0]

    def epigraph_x(x):
        J = np.zeros((k, n + 2 + m))
        J[:, :n], J[:, n] = -ocp.model(shot, x[:n])[1], 1.0
        return J

    # f >= (excess + its derivative d) / FORCE_SCALE_N for each force bound
    Jf = np.hstack([-Gf, np.zeros((m, 2)), np.eye(m)])

    # the penalised bound as a linear (time) or epigraph (clonk) inequality on the slack
    A = np.zeros(n + 2 + m)
    if kind == "clonk":
        A[:n], A[n + 1] = -1e3 * shot.d_t_lock, 1.0
        b = 1e3 * (shot.t_lock - objective.max_time_s)  # s >= 1e3 (t + dt d - T)
    else:
        A[n], A[n + 1] = -1.0, 1.0
        b = -objective.max_clonk_rad_s ** 2 if kind == "time" else 0.0  # s >= a - C^2
    R = np.zeros((2 * (n - 1), n + 2 + m))
    R[:n - 1, :n], R[n - 1:, :n] = -D, D
    cons = [{"type": "ineq", "fun": epigraph, "jac": epigraph_x},
            {"type": "ineq", "fun": lambda x: R @ x + np.concatenate([1 - DP, 1 + DP]), "jac": lambda x: R}]
    if kind != "weighted":
        cons.append({"type": "ineq", "fun": lambda x: np.array([A @ x - b]), "jac": lambda x: A[None, :]})
    if m:
        cons.append({"type": "ineq", "fun": lambda x: Jf @ x - C, "jac": lambda x: Jf})
    bounds = ([(max(-radius, -Pi), min(radius, pmax - Pi)) for Pi in P]
              + [(0.0, None), (0.0, None if kind != "weighted" else 0.0)] + [(0.0, None)] * m)
    a0 = float(shot.clonk_sq.max())
    s0 = {"clonk": 1e3 * max(0.0, shot.t_lock - (objective.max_time_s or 0.0)),
          "time": max(0.0, a0 - (objective.max_clonk_rad_s or 0.0) ** 2)}.get(kind, 0.0)
    x0 = np.concatenate([np.zeros(n), [a0, s0], np.maximum(C, 0.0)])
    r = minimize(f, x0, jac=f_x, bounds=bounds, constraints=cons, method="SLSQP",
                 options={"maxiter": 200, "ftol": 1e-12})
    d = np.clip(r.x[:n], [lo for lo, _ in bounds[:n]], [hi for _, hi in bounds[:n]]) if np.all(np.isfinite(r.x)) \
        else np.zeros(n)
    clonk_sq, _, t_lock = ocp.model(shot, d)  # the model's merit of the step SLSQP returned, met or not
    return d, _merit(objective, float(clonk_sq.max()), t_lock, FORCE_SCALE_N * (C + Gf @ d))


def trust_region(ocp: EngagementOCP, objective: Objective, P0: np.ndarray, max_iter: int = 40, progress=None,
                 verbose: bool = False) -> TrustRegionResult:
    """A trust-region Gauss-Newton SQP on the shooting.

    Each iteration minimises the Gauss-Newton model of an exact-penalty merit (the
    clonk^2 as the Gramian's quadratic form of the linearised lock-up state, the
    engagement time linearised) within a box of the knots, then shoots the step: it is
    accepted only when the simulated merit falls by at least a tenth of the predicted
    fall, and the box grows or shrinks with that ratio (the classical rule). So every
    accepted iterate is a real engagement, better than the last; a step across a
    nonsmooth point of the NLP (a stage sequence that changes) is refused, not taken.

    Parameters
    ----------
    ocp : EngagementOCP
    objective : Objective
    P0 : (n,) ndarray
        The warm start, scaled knots (``P_SCALE``).
    max_iter : int
        Trust-region iterations (each one shooting; an accepted step adds its sensitivities).
    progress : callable, optional
        ``progress(iteration, shot)`` after every accepted step.
    verbose : bool
        One line per iteration on stderr.
    """
    P = np.clip(np.asarray(P0, float), 0.0, ocp.p_max / P_SCALE)
    forces = objective.force_bounds
    shot = ocp.shoot(P, forces=forces)
    phi, radius = _shot_merit(objective, shot), RADIUS_START
    status, converged = "maximum iterations", False
    for it in range(1, max_iter + 1):
        d, model = _subproblem(ocp, objective, shot, P, radius)
        predicted = phi - model
        if predicted <= 1e-6 * abs(phi):
            status, converged = "the model predicts no further descent", True
            break
        trial = np.clip(P + d, 0.0, ocp.p_max / P_SCALE)
        try:
            new = ocp.shoot(trial, derivatives=False)
            phi_new = _shot_merit(objective, new)
        except SolverError:  # a step that does not engage within t_max
            new, phi_new = None, math.inf
        ratio, step = (phi - phi_new) / predicted, float(np.max(np.abs(d)))
        if verbose:
            print(f"trust region {it}: merit {phi:.5g} -> {phi_new:.5g} (predicted {model:.5g}), "
                  f"ratio {ratio:.2f}, radius {radius * P_SCALE / 1e6:.3g} MPa", file=sys.stderr)
        if ratio > 0.1:
            try:
                shot = ocp.shoot(trial, forces=forces)
            except SolverError:  # no sensitivities there: refuse the step
                radius = 0.5 * step
                continue
            P, phi = trial, phi_new
            if progress:
                progress(it, shot)
            if ratio > 0.75 and step > 0.9 * radius:
                radius = min(2.0 * radius, RADIUS_MAX)
            elif ratio < 0.25:
                radius *= 0.5
        else:
            radius = 0.5 * step
        if radius < RADIUS_MIN:
            status, converged = f"trust region below {RADIUS_MIN * P_SCALE / 1e3:g} kPa", True
            break
    return TrustRegionResult(P, it, converged, status)


def _feasibility(objective: Objective):
    """``shot -> cost`` of an iterate that meets the objective's bounds (1e-4 relative slack on time and
    clonk, :data:`FORCE_TOL_N` on a sleeve-force bound), else None."""
    def cost(shot: _Shot):
        if not objective.meets_force_bounds(shot.forces):
            return None
        clonk = float(np.sqrt(max(shot.clonk_sq.max(), 0.0)))
        if objective.kind == "clonk":
            return clonk if shot.t_lock <= objective.max_time_s * (1 + 1e-4) else None
        if objective.kind == "time":
            return shot.t_lock if clonk <= objective.max_clonk_rad_s * (1 + 1e-4) else None
        return clonk + objective.weight * shot.t_lock
    return cost


def _hat_weights(times: np.ndarray, t: float) -> np.ndarray:
    """d p_L(t) / d (knot pressures) of the piecewise-linear profile on ``times`` (last value held)."""
    w = np.zeros(times.size)
    if t >= times[-1]:
        w[-1] = 1.0
        return w
    i = int(np.searchsorted(times, t, side="right") - 1)
    a = (t - times[i]) / (times[i + 1] - times[i])
    w[i], w[i + 1] = 1.0 - a, a
    return w


def _slope(prof: profiles.Profile, t: float) -> float:
    """d p_L / dt at ``t`` [Pa/s] (right-hand slope at a knot, as the profile is right-continuous)."""
    times, ps = np.asarray(prof.times), np.asarray(prof.pressures)
    if t >= times[-1]:
        return 0.0
    i = int(np.searchsorted(times, t, side="right") - 1)
    return float((ps[i + 1] - ps[i]) / (times[i + 1] - times[i]))


class _ShootingCallback(ca.Callback):
    """``P -> [lock-up time, clonk^2 per element]`` for IPOPT, with the shooting's exact Jacobian."""

    def __init__(self, ocp: EngagementOCP, progress=None, feasible=None):
        ca.Callback.__init__(self)
        self.ocp, self.progress, self.count = ocp, progress, 0
        # the best iterate that meets the bound: (cost, P), with ``feasible(shot) -> cost or None``
        self.feasible, self.best = feasible, None
        self.k = len(ocp.gramian.elements)  # the warm start's shooting built it
        self.construct("shoot", {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.ocp.n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1 + self.k, 1)

    def eval(self, arg):
        P = np.asarray(arg[0]).ravel()
        shot = self.ocp.shoot(P, derivatives=False)
        self.offer(P, shot)
        return [ca.DM(np.concatenate([[shot.t_lock], shot.clonk_sq]))]

    def offer(self, P, shot) -> None:
        """Keep ``P`` if it is the best iterate so far that meets the bound (IPOPT may end on a worse one)."""
        cost = self.feasible(shot) if self.feasible else None
        if cost is not None and (self.best is None or cost < self.best[0]):
            self.best = (cost, P.copy())

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac_cb = _ShootingJacobian(self, name, opts)
        return self._jac_cb


class _ShootingJacobian(ca.Callback):
    def __init__(self, parent: _ShootingCallback, name, opts):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.parent.ocp.n, 1) if i == 0 else ca.Sparsity.dense(1 + self.parent.k, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1 + self.parent.k, self.parent.ocp.n)

    def eval(self, arg):
        shot = self.parent.ocp.shoot(np.asarray(arg[0]).ravel(), derivatives=True)
        self.parent.count += 1
        if self.parent.progress:
            self.parent.progress(self.parent.count, shot)
        return [ca.DM(np.vstack([shot.d_t_lock[None, :], shot.d_clonk_sq]))]


# ------------------------------------------------------------------ verification
@dataclass(frozen=True)
class Verification:
    """An optimum re-simulated on the full hybrid simulator (default options, full clonk window)."""

    engagement_time_s: float
    clonk_max_rad_s: float
    second_bump_ratio: float | None
    lockup_impulse_nms: float
    time_error: float
    clonk_error: float
    sequence_changed: bool
    verified: bool
    result: Result = field(repr=False)
    peak_sleeve_force_n: float | None = None  # peak |F_axial| from the command to lock-up [N]
    force_bounds_met: bool = True  # the objective's sleeve-force bounds hold in the simulation (FORCE_TOL_N)


#: Agreement that makes an optimum verified (BRIEF section 5): relative errors.
TIME_TOL, CLONK_TOL = 0.02, 0.10


def verify(params: PowertrainParams, sol: Solution, profile: profiles.Profile | None = None, chamfer: int = +1,
           options: Options | None = None, warm_sequence: list | None = None) -> Verification:
    """Re-simulate ``profile`` (default ``sol.profile``; pass the one read back from its file) and compare."""
    res = Simulator(params, profile or sol.profile, "no-backlash", options).run(chamfer)
    m = measures.engagement_measures(res)
    seq = [(e["source"], e["guard"]) for e in res.transitions]
    te = abs(m.engagement_time_s / sol.engagement_time_s - 1.0)
    ce = abs(m.clonk.max_rad_s / sol.clonk_max_rad_s - 1.0) if sol.clonk_max_rad_s > 0 else math.inf
    changed = warm_sequence is not None and seq != list(warm_sequence)
    peaks = force_peaks(res)
    return Verification(m.engagement_time_s, float(m.clonk.max_rad_s), m.second_bump_ratio, m.lockup_impulse_nms,
                        te, ce, changed, bool(te <= TIME_TOL and ce <= CLONK_TOL), res,
                        peaks["engagement"].value_n if "engagement" in peaks else None,
                        sol.objective is None or sol.objective.meets_force_bounds(peaks))


# ------------------------------------------------------------------------- front
def dominates(time_a_s: float, clonk_a_rad_s: float, time_b_s: float, clonk_b_rad_s: float) -> bool:
    """Whether engagement ``a`` dominates ``b``: no slower and strictly quieter, or no louder and strictly faster.

    Parameters
    ----------
    time_a_s, clonk_a_rad_s : float
        Engagement time [s] and clonk max [rad/s] of ``a``.
    time_b_s, clonk_b_rad_s : float
        The same of ``b``.

    Returns
    -------
    bool
        False for identical points (neither is better) and for any NaN.
    """
    return ((time_a_s <= time_b_s and clonk_a_rad_s < clonk_b_rad_s)
            or (clonk_a_rad_s <= clonk_b_rad_s and time_a_s < time_b_s))


#: The constant line pressures [Pa] the front is laid out against and must dominate.
BASELINE_PRESSURES = (1e6, 2e6, 3e6, 4e6, 5e6, 10e6)


def constant_run(params: PowertrainParams, pressure_pa: float, options: Options | None = None) -> Result:
    """The no-backlash engagement at constant line pressure ``pressure_pa`` [Pa]."""
    return _constant_simulator(params, options or Options()).run(+1, profile=profiles.constant(pressure_pa))


@functools.lru_cache(maxsize=4)
def _constant_simulator(params: PowertrainParams, options: Options) -> Simulator:
    """One build for every constant pressure of a bisection (a simulator runs any of them as a fresh one would)."""
    return Simulator(params, profiles.constant(1e6), "no-backlash", options)


def minimum_time(params: PowertrainParams, options: Options | None = None) -> float:
    """The fastest engagement the actuator allows [s]: constant ``p_max`` from the command on.

    A higher pressure shortens every stage, and a constant needs no slope, so no
    profile within ``[0, p_max]`` engages sooner (the OCP's minimum-time test checks it).
    """
    return constant_run(params, params.actuator.p_max, options).engagement_time_s


#: Relative tolerance on the engagement time of the equal-time constant pressure [-].
TIME_RTOL = 1e-3
#: Bisection stops when the bracket is this narrow relative to its upper end [-], met or not:
#: a jump of the engagement time (a change of stage sequence) cannot be bisected away.
BRACKET_RTOL = 1e-9


def constant_of_time(params: PowertrainParams, time_s: float, rtol: float = TIME_RTOL,
                     options: Options | None = None) -> float:
    """The constant line pressure [Pa] whose engagement time is ``time_s`` [s] (:func:`bisect_pressure`).

    Where the engagement time jumps across ``time_s`` (it has steps in the pressure, where
    the sleeve only just traps the gear), the faster side: its time is within the bound.
    Raises :class:`InputError` when ``time_s`` is below the time at ``p_max``.
    """
    to_lockup = dataclasses.replace(options or Options(), post_lockup=1e-6)  # no clonk window needed

    def time_at(p_pa):
        try:
            return constant_run(params, p_pa, to_lockup).engagement_time_s
        except SolverError:  # too low to engage within t_max
            return math.inf

    b = bisect_pressure(time_at, time_s, 2e5, params.actuator.p_max, rtol)
    return b.best[0] if b.converged else b.high[0]


@dataclass(frozen=True)
class Bisection:
    """The outcome of :func:`bisect_pressure`.

    Attributes
    ----------
    low, high : (float, float)
        The final bracket as ``(pressure_pa, engagement_time_s)``: ``low`` engages no
        faster than the target, ``high`` no slower.
    best : (float, float)
        The trial whose engagement time is closest to the target.
    converged : bool
        ``best`` is within the tolerance. False means the engagement time jumps across the
        target between ``low`` and ``high``, which are then :data:`BRACKET_RTOL` apart.
    trials : list of (float, float)
        Every evaluation, in order (the bracket ends first).
    """

    low: tuple
    high: tuple
    best: tuple
    converged: bool
    trials: list


def bisect_pressure(engagement_time_s, target_s: float, low_pa: float, high_pa: float,
                    rtol: float = TIME_RTOL, bracket_rtol: float = BRACKET_RTOL) -> Bisection:
    """Bisection on a constant pressure for an engagement time that falls with pressure.

    Parameters
    ----------
    engagement_time_s : callable
        Constant line pressure [Pa] -> engagement time [s].
    target_s : float
        The engagement time to match [s].
    low_pa, high_pa : float
        The bracket [Pa]; ``engagement_time_s(high_pa) <= target_s <= engagement_time_s(low_pa)``.
    rtol : float
        Stop when a trial is within ``rtol * target_s`` of the target [-].
    bracket_rtol : float
        Stop, unconverged, when the bracket is narrower than ``bracket_rtol * high_pa`` [-]:
        the engagement time jumps across the target there.

    Returns
    -------
    Bisection

    Raises
    ------
    InputError
        ``target_s`` is outside the engagement times of the bracket's ends.
    """
    trials = []

    def trial(p_pa):
        trials.append((p_pa, float(engagement_time_s(p_pa))))
        return trials[-1]

    lo, hi = trial(low_pa), trial(high_pa)
    if not hi[1] <= target_s <= lo[1]:
        raise InputError(f"no constant pressure in {low_pa / 1e6:g}..{high_pa / 1e6:g} MPa engages in "
                         f"{1e3 * target_s:.3f} ms (those ends take {1e3 * lo[1]:.3f} and {1e3 * hi[1]:.3f} ms)")

    def closest():
        return min(trials, key=lambda e: abs(e[1] - target_s))

    while abs(closest()[1] - target_s) > rtol * target_s and hi[0] - lo[0] > bracket_rtol * high_pa:
        mid = trial(0.5 * (lo[0] + hi[0]))
        if mid[1] > target_s:
            lo = mid
        else:
            hi = mid
    best = closest()
    return Bisection(lo, hi, best, abs(best[1] - target_s) <= rtol * target_s, trials)


@dataclass
class FrontPoint:
    """One point of the epsilon-constraint front: the bound, the optimum and its verification."""

    max_time_s: float
    solution: Solution
    verification: Verification
    warm: str  # which warm start it came from


def _knots(ocp: EngagementOCP, prof: profiles.Profile) -> np.ndarray:
    """``prof`` at the OCP's knot times, scaled and within the bounds."""
    return np.clip([prof.value(t) / P_SCALE for t in ocp.times], 0.0, ocp.p_max / P_SCALE)


def _stretched(prof: profiles.Profile, factor: float) -> profiles.PiecewiseLinear:
    """``prof`` slowed down in time by ``factor`` (its knots' times scaled), a warm start for a longer bound."""
    return _profile(np.asarray(prof.times) * factor, np.asarray(prof.pressures), source="<stretched optimum>")


#: The boost warm-start family: ``p_L`` held at a boost level (fractions of ``p_max``) up to a switch time,
#: then down at the rate limit to :data:`BOOST_LOW_PA` and held: synchronise fast, reach the dog teeth slowly.
BOOST_LEVELS = (1.0, 5.0 / 6.0, 0.5)
#: The boost family's low level [Pa]; its switch times, uniform over ``[0, BOOST_SPAN T)``; how many of the
#: quietest boosts the front solves from. The clonk swings by 2x between switch times 0.5 ms apart (the
#: phase of the driveline's ringing at lock-up), so a scan finds basins a local method cannot.
BOOST_LOW_PA, BOOST_SWITCHES, BOOST_SPAN, BOOST_STARTS = 0.5e6, 12, 0.6, 2


def boost_starts(ocp: EngagementOCP, max_time_s: float, count: int = BOOST_STARTS) -> list[tuple[np.ndarray, float]]:
    """The ``count`` quietest boost profiles (:data:`BOOST_LEVELS`) that engage within ``max_time_s`` [s].

    Scans the family with value-only shootings (no derivatives, about 0.25 s each).
    Returns ``(scaled knots, clonk [rad/s])`` pairs, quietest first; empty when none
    engages in time.
    """
    cost, found = _feasibility(Objective("clonk", max_time_s=max_time_s)), []
    p_max, rate = ocp.p_max, ocp.p_rate_max
    for level in BOOST_LEVELS:
        high = level * p_max
        for t_switch in np.arange(BOOST_SWITCHES) * BOOST_SPAN * max_time_s / BOOST_SWITCHES:
            ramp_end = t_switch + (high - BOOST_LOW_PA) / rate
            prof = (_profile([0.0, t_switch, ramp_end], [high, high, BOOST_LOW_PA]) if t_switch > 0
                    else _profile([0.0, ramp_end], [high, BOOST_LOW_PA]))
            P = _knots(ocp, prof)
            try:
                c = cost(ocp.shoot(P, derivatives=False))
            except SolverError:  # does not engage within the simulator's t_max
                continue
            if c is not None:
                found.append((P, c))
    return sorted(found, key=lambda e: e[1])[:count]


#: A worker's OCP of its last bound: ``(key, EngagementOCP)``, rebuilt when the bound changes.
_WORKER_OCP: list = []


def _solve_start(case):
    """One start of one bound (runs in a worker process): build the bound's OCP once, then solve."""
    (params, T, transcription, options), objective, P0, max_iter, verbose = case
    key = (T, transcription)  # the pool lives for one front(), so its model does not change
    if not _WORKER_OCP or _WORKER_OCP[0][0] != key:
        _WORKER_OCP[:] = [(key, EngagementOCP(params, T, transcription, options=options))]
    return _run_start(_WORKER_OCP[0][1], objective, P0, max_iter, verbose)


def _run_start(ocp: EngagementOCP, objective, P0, max_iter, verbose):
    """``(Solution, the start's stage sequence)`` of one start, or its SolverError (returned, to cross processes)."""
    try:
        return ocp.solve(objective, P0, verbose=verbose, max_iter=max_iter), list(ocp.warm_sequence)
    except SolverError as exc:
        return exc


def _solve_starts(engine, ocp, problem, objective, starts, max_iter, verbose) -> list:
    """Every start's :func:`_run_start` outcome, on the engine's workers or here."""
    if engine is None or len(starts) < 2:
        return [_run_start(ocp, objective, P0, max_iter, verbose) for P0 in starts]
    futures = [engine.submit((problem, objective, P0, max_iter, verbose), fn=_solve_start) for P0 in starts]
    return [engine.result(f) for f in futures]


def front(params: PowertrainParams, max_times, transcription: HybridShooting | None = None, progress=None,
          verbose: bool = False, max_iter: int = 40, options: Options | None = None,
          constants: dict | None = None, workers: int = 2, max_second_bump: float | None = None,
          max_sleeve_force_n: float | None = None) -> list[FrontPoint]:
    """The epsilon-constraint sweep: minimum clonk for every engagement-time bound in ``max_times`` [s].

    Bounds are solved shortest first, each from several warm starts, and the best optimum is kept:

    * the constant pressure of that engagement time (feasible by construction, so the
      optimum is no louder than it);
    * the quietest boost profiles within the bound (:func:`boost_starts`).

    The previous optimum stretched to the new bound is solved from too when it starts
    below the best optimum, and a shorter bound's verified optimum that is quieter still
    is kept as this bound's (it meets the longer bound), so the front's clonk never rises
    with the bound. Every optimum is verified on the full simulator
    (:func:`verify`). The solution's ``solve_time_s`` is the bound's whole wall time
    (the scan and every start). ``progress(i, n, bound, phase)`` reports. ``constants`` maps a
    bound [s] to a constant pressure [Pa] known to engage in that time (the baselines'), which
    spares its bisection. ``workers`` > 1 solves a bound's starts in that many processes at once
    (the sweep's local engine); 1 solves them one after the other here. ``max_second_bump`` [-] and
    ``max_sleeve_force_n`` [N] bound the sleeve force at every point (:class:`Objective`); a point whose
    simulation breaks them is kept and reported (``Verification.force_bounds_met``), never dropped.

    Raises
    ------
    InputError
        A bound below the fastest engagement the actuator allows (one line with that time).
    """
    bounds = sorted(float(t) for t in max_times)
    forces = {"max_second_bump": max_second_bump, "max_sleeve_force_n": max_sleeve_force_n}
    Objective("clonk", max_time_s=1.0, **forces)  # a bad force bound stops before any work
    t_min = minimum_time(params, options)
    if bounds[0] < t_min:
        raise InputError(f"--max-time {bounds[0] * 1e3:.4g} ms is below the fastest engagement the actuator "
                         f"allows, {t_min * 1e3:.4g} ms (constant p_max = {params.actuator.p_max / 1e6:g} MPa)")
    engine = None
    if workers > 1:
        from dctctrl.sweep import LocalEngine  # the sweep's process pool: forkserver workers, Ctrl-C in the parent

        engine = LocalEngine(workers)
    try:
        return _front(params, bounds, transcription, progress, verbose, max_iter, options, constants, engine, forces)
    except BaseException:
        if engine is not None:
            engine.abort()
            engine = None
        raise
    finally:
        if engine is not None:
            engine.close()


def _front(params, bounds, transcription, progress, verbose, max_iter, options, constants, engine, forces):
    points, previous = [], None
    for i, T in enumerate(bounds):
        t0 = time.perf_counter()
        objective = Objective("clonk", max_time_s=T, **forces)
        if progress:
            progress(i, len(bounds), T, "warm starts")
        ocp = EngagementOCP(params, T, transcription, options=options)
        p_equal = (constants or {}).get(T) or constant_of_time(params, T, options=options)
        starts = [(_knots(ocp, profiles.constant(p_equal)), "constant")]
        starts += [(P, "boost") for P, _ in boost_starts(ocp, T)]
        if progress:
            progress(i, len(bounds), T, f"solving from {len(starts)} starts")
        best, failure = None, None
        for (P0, name), outcome in zip(starts, _solve_starts(engine, ocp, (params, T, transcription, options),
                                                              objective, [P for P, _ in starts], max_iter, verbose)):
            if isinstance(outcome, SolverError):  # no sensitivities at this start: the others go on
                failure = outcome
                continue
            sol, sequence = outcome
            # evaluated on this OCP, so that every start is judged by the same Gramian
            sol = ocp._solution(np.asarray(sol.profile.pressures) / P_SCALE, sol.success, sol.status, sol.iterations,
                                0.0, objective)
            if best is None or _better(objective, ocp, sol, best[0]):
                best = (sol, name, sequence)
        if best is None:
            raise failure
        if previous is not None:
            # the neighbouring optimum, stretched: solved from too when it starts below the best optimum
            P1 = _knots(ocp, _stretched(previous.solution.profile, T / previous.max_time_s))
            try:
                c1 = _feasibility(objective)(ocp.shoot(P1, derivatives=False))
            except SolverError:
                c1 = None
            if c1 is not None and (c1 < best[0].clonk_max_rad_s or not _meets(objective, ocp, best[0])):
                if progress:
                    progress(i, len(bounds), T, "solving from the previous optimum")
                try:
                    alt = ocp.solve(objective, P1, verbose=verbose, max_iter=max_iter)
                except SolverError:
                    alt = best[0]
                if alt.engagement_time_s <= T * (1 + 1e-4) and _better(objective, ocp, alt, best[0]):
                    best = (alt, "previous optimum", list(ocp.warm_sequence))
        if progress:
            progress(i, len(bounds), T, "verifying")
        sol, warm_name, warm_sequence = best
        sol.solve_time_s = time.perf_counter() - t0
        ver = verify(params, sol, warm_sequence=warm_sequence)
        # a shorter bound's optimum meets this bound too: where it is quieter, it is this bound's optimum
        # (the starts above are local; the clonk of a profile is rugged, so resampling it loses it)
        shorter = min((pt for pt in points if pt.verification.verified and pt.verification.force_bounds_met),
                      default=None, key=lambda pt: pt.verification.clonk_max_rad_s)
        if shorter is not None and (shorter.verification.clonk_max_rad_s < ver.clonk_max_rad_s
                                    or not ver.force_bounds_met):
            sol = dataclasses.replace(shorter.solution, objective=objective, solve_time_s=sol.solve_time_s)
            ver, warm_name = shorter.verification, f"optimum of {shorter.max_time_s * 1e3:.2f} ms"
        points.append(FrontPoint(T, sol, ver, warm_name))
        previous = points[-1]
    return points


def _meets(objective: Objective, ocp: EngagementOCP, sol: Solution) -> bool:
    """Whether ``sol`` meets the objective's sleeve-force bounds on the OCP's shooting (no shooting without
    bounds)."""
    if not objective.force_bounds:
        return True
    return objective.meets_force_bounds(ocp.shoot(np.asarray(sol.profile.pressures) / P_SCALE,
                                                  derivatives=False).forces)


def _better(objective: Objective, ocp: EngagementOCP, a: Solution, b: Solution) -> bool:
    """Whether optimum ``a`` beats ``b``: meeting the force bounds first, then quieter."""
    ma, mb = _meets(objective, ocp, a), _meets(objective, ocp, b)
    return ma if ma != mb else a.clonk_max_rad_s < b.clonk_max_rad_s
