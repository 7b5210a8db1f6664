"""The line-pressure OCP of one parameter set: its shooting through the phases, exact derivatives, solve.

:class:`EngagementOCP` shoots the simulator's stages up to lock-up for a knot vector,
carries the phases' forward sensitivities across every event (the implicit-function rule
for the event time, the Jacobians of ``reset`` and ``transfer``), and solves the NLP with
:mod:`dctctrl.ocp.solvers`; :class:`Solution` is its optimum.

Units: SI throughout (Pa, s, rad/s, N); the knots are scaled by :data:`dctctrl.ocp.shooting.P_SCALE`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dctctrl import profiles
from dctctrl.errors import InputError, SolverError
from dctctrl.gramian import ClonkGramian, clonk_gramian
from dctctrl.ocp.objective import Objective
from dctctrl.ocp.shooting import (P_SCALE, HybridShooting, _hat_weights, _native_stderr_muted, _PhaseSensitivity,
                                  _profile, _Shot, _slope, force_peaks)
from dctctrl.ocp.solvers import _ipopt, trust_region
from dctctrl.params import PowertrainParams
from dctctrl.simulate import Options, Result, Simulator
from dctctrl.stages import FINAL_STAGE, StageTable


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
        P, success, status, iterations, wall = _ipopt(self, objective, P0, warm_shot, max_iter, progress, verbose)
        return self._solution(P, success, status, iterations, wall, objective)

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
