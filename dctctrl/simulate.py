"""Hybrid simulation of a synchronizer engagement: chained per-stage CasADi integrations.

One entry point, :func:`simulate`. Each stage of :data:`dctctrl.powertrain.STAGES`
is its own assembled model (its own couplings, hence its own coordinates). A
stage is integrated with CVODES on a fixed output grid; after every chunk the
stage's switching indicators are checked on the grid, and a sign change
(+ to -) is located to ``event_tol`` seconds by Brent's method on a second,
time-scaled integrator started from the last grid point. At the event the state
is carried into the next stage's model body by body: positions are kept, and the
speed of each new coordinate conserves the momentum of the bodies it gathers (a
perfectly plastic impact where a coupling closes with relative speed).

Indicators are written to *decrease* through zero at their event (the direction
CVODES-style root finding reports reliably).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from dctctrl import integrators, metrics
from dctctrl.assembly import Model
from dctctrl.components import LashedSynchronizer
from dctctrl.errors import InputError, SolverError
from dctctrl.integrators import STAT_KEYS, Cvodes, StageODE
from dctctrl.linear import lash_free_parameters, rigid_body_pattern, stiffness_jacobian
from dctctrl.params import PowertrainParams
from dctctrl.powertrain import STAGE_PARAMETERS, STAGES, VARIANTS, build, propshaft_bodies
from dctctrl.profiles import Profile, check_limit


@dataclass(frozen=True)
class Options:
    """Solver settings.

    Attributes
    ----------
    rtol, atol : relative and absolute tolerance of CVODES.
    dt_out : output sample period [s] (also the event-detection grid).
    chunk : output samples per integrator call.
    post_lockup : simulated time after full engagement [s] (the clonk window plus margin).
    t_max : give up if full engagement has not happened by then [s].
    event_tol : event-time tolerance [s].
    integrator : :class:`dctctrl.integrators.Cvodes` (default) or :class:`dctctrl.integrators.Scipy`.
    max_events : stop with an error after this many stage changes (chattering).
    compiled : run the stage functions (CVODES right-hand side, Jacobian and quadratures,
        indicators, outputs) as C compiled once per machine (:func:`dctctrl.integrators.compiled`);
        same results, about 2x faster runs, after 15-20 s of compiling the first time a model
        variant is simulated on a machine (the profile's values are parameters, not code).
    """

    rtol: float = 1e-8
    atol: float = 1e-10
    dt_out: float = 1e-5
    chunk: int = 200
    post_lockup: float = 0.11
    t_max: float = 1.0
    event_tol: float = 1e-12
    integrator: object = None  # a method from dctctrl.integrators; None: Cvodes()
    max_events: int = 200
    compiled: bool = False


#: Named output signals and their units.
SIGNAL_UNITS = {
    "p_L": "Pa", "valve_opening": "-", "p_A": "Pa", "p_B": "Pa", "x_sleeve": "m", "v_sleeve": "m/s",
    "F_piston": "N", "F_axial": "N", "T_cone": "N m", "slip": "rad/s", "T_dog": "N m", "film": "m",
}


@dataclass
class Result:
    """A simulated engagement: named signals on one time base, stages, events and audit."""

    model: str
    variant: str
    profile: Profile
    chamfer: int
    t: np.ndarray
    signals: dict
    units: dict
    stages: list
    events: list
    lockup: dict
    audit: dict
    options: Options
    propshaft: list = field(default_factory=list)
    rigid_ratios: dict = field(default_factory=dict)
    #: solver counters of this run (:data:`dctctrl.integrators.STAT_KEYS`) per stage and in total
    solver_stats: dict = field(default_factory=dict)

    @property
    def engagement_time_s(self) -> float:
        return metrics.engagement_time(self.stages, final_stage="engaged")

    def stage_window(self, *names) -> tuple[float, float]:
        return metrics.stage_window(self.stages, *names)

    def lockup_impulse_nms(self) -> float:
        """Angular impulse through the dog teeth at lock-up [N m s].

        No backlash: the plastic impact of gear and hub (momentum exchange). With
        backlash: the largest |integral of the dog-teeth torque| within 5 ms of
        the trap, i.e. the momentum the first tooth impacts carry.
        """
        if self.variant == "no-backlash":
            return float(self.lockup["impulse_nms"])
        t0 = self.lockup["t_s"]
        sel = (self.t >= t0) & (self.t <= t0 + 5e-3)
        t, T = self.t[sel], self.signals["T_dog"][sel]
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (T[1:] + T[:-1]) * np.diff(t))])
        return float(np.max(np.abs(integral)))

    def second_bump_ratio(self) -> float | None:
        """Peak sleeve axial force in dog indexing over the peak during synchronization (blocking).

        ``None`` when a stage took no time (e.g. the slip vanished before the cone ran dry).
        """
        names = [s["name"] for s in self.stages if s["end_s"] > s["start_s"]]
        if "blocking" not in names or "dog_indexing" not in names:
            return None
        return metrics.second_bump_ratio(self.t, self.signals["F_axial"], self.stage_window("blocking"),
                                         self.stage_window("dog_indexing"))

    def summary(self) -> dict:
        """The JSON contract of ``dctctrl simulate``."""
        c = self.clonk()
        return {
            "model": self.model, "variant": self.variant, "pressure_pa": self.profile.max_pressure(),
            "profile": self.profile.to_dict(), "chamfer": "+" if self.chamfer > 0 else "-",
            "engagement_time_s": self.engagement_time_s,
            "stages": [{"name": s["name"], "start_s": float(s["start_s"]), "end_s": float(s["end_s"])}
                       for s in self.stages],
            "events": [{**e, "t_s": float(e["t_s"])} for e in self.events],
            "lockup_impulse_nms": self.lockup_impulse_nms(),
            "slip_at_lockup_rad_s": float(self.lockup["slip_before_rad_s"]),
            "second_bump_ratio": self.second_bump_ratio(),
            "clonk": {"elements_rad_s": [float(v) for v in c.elements_rad_s], "max_rad_s": float(c.max_rad_s)},
            "energy_audit": {k: float(v) for k, v in self.audit.items()},
            "solver": {"rtol": self.options.rtol, "atol": self.options.atol, "dt_out_s": self.options.dt_out},
        }

    def clonk(self) -> metrics.Clonk:
        """The clonk metric of BRIEF section 4 on the propshaft element speeds."""
        speeds = np.column_stack([self.signals[f"omega_{b}"] for b in self.propshaft])
        ratios = np.array([self.rigid_ratios[b] for b in self.propshaft])
        return metrics.clonk(self.t, speeds, self.signals["omega_T"], ratios, self.lockup["t_s"])


class _Stage:
    """One stage model with its integrators, indicators and output map."""

    def __init__(self, params, variant, name, profile, throttle, opts: Options):
        self.name = name
        self.model = m = build(params, variant, f"stage:{name}")
        t = ca.SX.sym("t")
        t0 = ca.SX.sym("t0")
        self.t_sym, self.t0_sym = t, t0
        # the profile's values are parameters: one build serves every profile with as many segments
        q = ca.SX.sym("q", profile.n_values)
        p = ca.vertcat(m.p_sym, q)  # every stage function takes the model's parameters, then q
        u_of = {"throttle": throttle, "T_e": 0.0, "p_L": profile.expr(t0 + t, q)}
        u = ca.vertcat(*[u_of[n] for n in m.input_names])
        xdot = ca.substitute(m.xdot_expr, m.u_sym, u)
        _, _, diss, pin = (ca.substitute(e, m.u_sym, u) for e in m.energy(m.x_sym, m.u_sym, m.p_sym))
        stored = ca.substitute(m.stored_power(m.x_sym, m.u_sym, m.p_sym), m.u_sym, u)
        quad = ca.vertcat(pin, diss, stored)
        self.u_fn = ca.Function("u", [t, t0, q], [u])
        self.indicators = self._indicators(params, u)
        if hasattr(self, "cone_torque"):
            self.cone_torque_fn = ca.Function("Tc", [m.x_sym, p, t, t0], [self.cone_torque])
        # a stage without events runs in one call: no solver restarts
        self.chunk = opts.chunk if self.indicators else int(math.ceil(opts.post_lockup / opts.dt_out))
        self.ode = StageODE(name, m.x_sym, ca.vertcat(p, t0), t, xdot, quad)
        self.integ = (opts.integrator or Cvodes()).build(self.ode, opts.dt_out, self.chunk, opts.rtol, opts.atol,
                                                         compiled=opts.compiled)
        self.g = ca.Function("g", [m.x_sym, p, t, t0], [ca.vertcat(*[e for _, e, _ in self.indicators])
                                                           if self.indicators else ca.SX(0, 1)])
        self.out_names, out = self._outputs(u)
        out = ca.vertcat(*out)
        # the definition of every output signal; the simulator evaluates it through ``outputs``
        self.out = ca.Function("out", [m.x_sym, p, t, t0], [out])
        self._scaled, self._nonlinear, self._scaled_col, a, c = _state_terms(out, m.x_sym, ca.vertcat(t, t0))
        self.scaled = ca.Function("out_scaled", [p], [a, c])
        self._scaled_p = None  # (p, a, c) of the last parameter vector seen
        # block maps: indicators on a chunk, on Brent's single samples, and the CasADi-side outputs
        maps = {}
        if self.indicators:
            maps["g"], maps["g_one"] = _Batched.block_map(self.g, 256), _Batched.block_map(self.g, 1)
        if self._nonlinear:
            nonlinear = ca.Function("out_nonlinear", [m.x_sym, p, t, t0], [out[self._nonlinear]])
            maps["out"] = _Batched.block_map(nonlinear, 256)
        if opts.compiled and maps:
            maps = dict(zip(maps, integrators.compiled(*maps.values())))  # one library per stage
        self.g_batch, self.g_one, self.nonlinear = (_Batched(maps[k]) if k in maps else None
                                                    for k in ("g", "g_one", "out"))

    def outputs(self, X, p, tau, t0) -> np.ndarray:
        """Every output signal (rows in ``out_names`` order) on the columns of ``X``.

        Parameters
        ----------
        X : (nx, n) array
            States [SI units of the coordinates].
        p : (np + nq,) array
            The stage parameters: the model's, then the profile's values (:meth:`Simulator.stage_parameters`).
        tau : (n,) array
            Sample times after ``t0`` [s].
        t0 : float
            Chunk start time [s].

        Returns
        -------
        (n_out, n) array
            The same values as ``out`` column by column, to the bit. Body speeds and
            angles, the sleeve and the internal states are one state times a
            parameter-only ratio plus an offset: one numpy product and sum per chunk;
            the rest goes through CasADi.
        """
        if self._scaled_p is None or not np.array_equal(self._scaled_p[0], p):
            self._scaled_p = (p.copy(), *(np.asarray(v).ravel() for v in self.scaled(p)))
        _, a, c = self._scaled_p
        Y = np.empty((len(self.out_names), X.shape[1]))
        Y[self._scaled] = a[:, None] * X[self._scaled_col] + c[:, None]
        if self._nonlinear:
            Y[self._nonlinear] = self.nonlinear(X, p, tau, t0)
        return Y

    def comp(self, name):
        return next((c for c in self.model.graph.components if c.name == name), None)

    def _indicators(self, params, u):
        """``(name, expression, next stage)``: each decreases through zero at its event."""
        m, s = self.model, self.model.state
        s = type(s)(s.theta, s.omega, {n: u[i] for i, n in enumerate(m.input_names)}, s.z)
        x = s.theta["sleeve"]
        slip = s.omega["P2"] - s.omega["R2"]
        P = dict(zip(m.p_names, [m.p_sym[i] for i in range(len(m.p_names))]))
        if self.name == "free_fly_1":
            return [("cone contact", P["synchronizer.ring_gap"] - x, "cone_wiping")]
        # a cone that breaks loose starts sliding from zero slip: the 1 um/s margin (at the cone
        # radius) keeps that start from reading as the next zero crossing
        slip_zero = P["stage.cone_sign"] * slip + 1e-6 / P["synchronizer.cone_radius"]
        if self.name == "cone_wiping":
            return [("film dry", s.z["cone.film"] - P["synchronizer.film_dry"], "blocking"),
                    ("slip zero", slip_zero, "cone_lock")]
        if self.name == "blocking":
            return [("slip zero", slip_zero, "cone_lock")]
        if self.name in ("cone_lock", "ring_unblocking"):
            chamfer = self.comp("ring_chamfer")
            limit = (P["synchronizer.mu_static"] * chamfer.axial_force(s) * P["synchronizer.cone_radius"]
                     / ca.sin(P["synchronizer.cone_angle"]))
            members = m.coordinates[m.coordinate_of("R2")[0]].members
            gear_side = [b for b in members if b not in ("R2", "S2")]
            T_cone = ca.substitute(m.coupling_load(gear_side, "P2"), m.u_sym, u)  # cone torque on the gear
            self.cone_torque = T_cone
            loose = ("cone breaks loose", limit - ca.fabs(T_cone), "blocking")
            if self.name == "cone_lock":
                ring_side = [b for b in members if b != "S2"]
                T_lug = ca.substitute(m.coupling_load(ring_side, "R2"), m.u_sym, u)  # lug torque on the ring
                # the lugs can only hold the ring back against the drag: it leaves when they would pull
                return [("ring leaves lugs", -P["stage.ring_side"] * T_lug, "ring_unblocking"), loose]
            behind_lugs = P["stage.ring_side"] * (P["stage.ring_anchor"] - (s.theta["R2"] - s.theta["S2"]))
            return [("ring passed", P["synchronizer.ring_gap"] + P["synchronizer.ring_chamfer_length"] - x,
                     "free_fly_2"), loose, ("ring back on lugs", 1e-7 + behind_lugs, "cone_lock")]
        if self.name == "free_fly_2":
            return [("dog contact", P["synchronizer.gear_gap"] - x, "dog_indexing")]
        if self.name == "dog_indexing":
            rest = (1 - P["synchronizer.dog_hit_fraction"]) * P["synchronizer.dog_chamfer_length"]
            return [("gear trapped", P["synchronizer.gear_gap"] + rest - x, "engaged")]
        return []

    def _outputs(self, u):
        m, s = self.model, self.model.state
        s = type(s)(s.theta, s.omega, {n: u[i] for i, n in enumerate(m.input_names)}, s.z)
        names, out = [], []

        def add(name, expr):
            names.append(name)
            out.append(ca.SX(expr) if not isinstance(expr, ca.SX) else expr)

        for b in m.body_names:
            add(f"omega_{b}", s.omega[b])
            add(f"theta_{b}", s.theta[b])
        add("p_L", s.u["p_L"])
        add("valve_opening", s.z["valve_apply.opening"])
        add("p_A", s.z["chamber_A.pressure"])
        add("p_B", s.z["chamber_B.pressure"])
        add("x_sleeve", s.theta["sleeve"])
        add("v_sleeve", s.omega["sleeve"])
        add("F_piston", self.comp("piston").pressure_force(s))
        chamfer = self.comp("ring_chamfer") or self.comp("dog_chamfer")
        add("F_axial", chamfer.axial_force(s) if chamfer else 0.0)
        cone = self.comp("cone")
        # cone torque on the ring: the friction law while it slides, the constraint torque while locked
        add("T_cone", cone.torque(s)[0] if cone is not None else -self.cone_torque)
        add("slip", s.omega["P2"] - s.omega["S2"])
        teeth = self.comp("sync2")
        if teeth is None:
            add("T_dog", 0.0)
        elif isinstance(teeth, LashedSynchronizer):
            add("T_dog", teeth.loads(s)["S2"])
        else:
            # rigid dog teeth: the hub S2 carries two constraints (teeth, ring lugs); the lug part is
            # minus the constraint load on the ring, whose only constraint is the lugs
            add("T_dog", ca.substitute(m.constraint_load["S2"] + m.constraint_load["R2"], m.u_sym, u))
        add("film", s.z["cone.film"] if "cone.film" in s.z else 0.0)
        return names, out


def _state_term(e: ca.SX, x: ca.SX, free: ca.SX):
    """``(j, a, c)`` with ``e`` computed as ``a * x[j] + c`` in the same rounding, or ``None``.

    ``a`` and ``c`` must not depend on ``free`` (the state and time). Only the
    literal forms ``x``, ``-x``, ``2x``, ``a*x`` (either order), each plus or minus
    ``c`` (either order), are accepted: a sign flip is exact, so ``c - a*x`` is
    ``(-a)*x + c`` bit for bit. Any other shape is left to CasADi.
    """
    def scaled(m):
        if m.is_symbolic():
            k = next((k for k in range(x.numel()) if ca.is_equal(m, x[k])), None)
            return None if k is None else (k, ca.SX(1))
        if m.is_op(ca.OP_NEG) or m.is_op(ca.OP_TWICE):
            inner = scaled(m.dep(0)) if m.dep(0).is_symbolic() else None
            return None if inner is None else (inner[0], ca.SX(-1 if m.is_op(ca.OP_NEG) else 2))
        if m.is_op(ca.OP_MUL):
            for s, a in ((m.dep(0), m.dep(1)), (m.dep(1), m.dep(0))):
                hit = scaled(s) if s.is_symbolic() else None
                if hit is not None and not ca.depends_on(a, free):
                    return hit[0], a
        return None

    hit = scaled(e)
    if hit is not None:
        return hit[0], hit[1], ca.SX(0)
    if e.is_op(ca.OP_ADD) or e.is_op(ca.OP_SUB):
        for i in (0, 1):
            m, c = e.dep(i), e.dep(1 - i)
            hit = scaled(m)
            if hit is None or ca.depends_on(c, free):
                continue
            sub = e.is_op(ca.OP_SUB)
            return hit[0], (-hit[1] if sub and i == 1 else hit[1]), (-c if sub and i == 0 else c)
    return None


def _state_terms(expr: ca.SX, x: ca.SX, t: ca.SX):
    """Split the rows of ``expr`` into one-state terms ``a(p) * x[j] + c(p)`` and the rest.

    ``t`` holds the time symbols. Returns ``(rows, rest, cols, a, c)``: the
    one-state rows, the other rows, each one-state row's state index ``j``, and
    SX columns of its ``a`` and ``c`` (functions of the parameters only).
    """
    free = ca.vertcat(x, t)
    rows, rest, cols, a, c = [], [], [], [], []
    for i in range(expr.numel()):
        hit = _state_term(expr[i], x, free)
        if hit is None:
            rest.append(i)
            continue
        rows.append(i)
        cols.append(hit[0])
        a.append(hit[1])
        c.append(hit[2])
    return rows, rest, cols, ca.vertcat(ca.SX(0, 1), *a), ca.vertcat(ca.SX(0, 1), *c)


class _Batched:
    """``fn(x, p, t, t0)`` on many samples: one call of ``mapped`` (:meth:`block_map`) per block of columns.

    The call goes through a :class:`casadi.FunctionBuffer` bound once to
    preallocated numpy arrays: converting a (nx, n) numpy array to a DM and the
    result back costs several times the evaluation itself. ``p`` and ``t0`` are
    shared by the block (``reduce_in``); a last, partial block is padded with
    copies of its last column, whose results are dropped.
    """

    def __init__(self, mapped: ca.Function):
        self.name, self.block, self.n_out = mapped.name(), mapped.size2_in(0), mapped.size1_out(0)
        # the buffers are viewed as dense (rows, block) arrays
        assert all(mapped.sparsity_in(i).is_dense() for i in range(4)) and mapped.sparsity_out(0).is_dense()
        self._buf, self._eval = mapped.buffer()
        flat = [np.zeros(mapped.nnz_in(i)) for i in range(4)]
        for i, a in enumerate(flat):
            self._buf.set_arg(i, memoryview(a))
        out = np.zeros(mapped.nnz_out(0))
        self._buf.set_res(0, memoryview(out))
        # column-major views of the bound buffers
        self._X, self._p, self._tau, self._t0 = flat[0].reshape((-1, self.block), order="F"), *flat[1:]
        self._Y = out.reshape((-1, self.block), order="F")

    @staticmethod
    def block_map(fn: ca.Function, block: int) -> ca.Function:
        """``fn`` on ``block`` columns of ``x`` and ``t`` with one ``p`` and ``t0``: what ``_Batched`` runs."""
        return fn.map(f"{fn.name()}_block{block}", "serial", block, [1, 3], [])

    def __call__(self, X, p, tau, t0) -> np.ndarray:
        """``fn`` on each column of ``X`` at time ``t0 + tau``; returns (n_out, n)."""
        n, B = X.shape[1], self.block
        Y = np.empty((self.n_out, n))
        self._p[:] = p
        self._t0[0] = t0
        for a in range(0, n, B):
            b = min(n, a + B)
            m = b - a
            self._X[:, :m] = X[:, a:b]
            self._tau[:m] = tau[a:b]
            if m < B:
                self._X[:, m:] = X[:, b - 1:b]
                self._tau[m:] = tau[b - 1]
            self._eval()
            if self._buf.ret() != 0:
                raise SolverError(f"evaluation of {self.name} failed")
            Y[:, a:b] = self._Y[:, :m]
        return Y


class Simulator:
    """Builds the stage models of one parameter set, variant and profile once; runs engagements."""

    def __init__(self, params: PowertrainParams, profile: Profile, variant: str = "no-backlash",
                 options: Options | None = None):
        if variant not in VARIANTS:
            raise InputError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
        self.params, self.profile, self.variant = params, profile, variant
        check_limit(profile, self.params.actuator.p_max)
        self.opts = options or Options()
        throttle = params.operating_point.throttle
        names = STAGES
        self.stages = {n: _Stage(params, variant, n, profile, throttle, self.opts) for n in names}
        # rigid-body speed ratio of each propshaft element to the wheel (for the clonk metric)
        ref = build(params, variant)
        r = rigid_body_pattern(ref)
        self.rigid_ratios = {b: ref.coordinate_of(b)[1] * r[ref.coordinate_of(b)[0]] for b in propshaft_bodies(params)}
        self._x0 = None  # the steady initial state, once solved

    def accepts(self, profile: Profile) -> bool:
        """Whether ``profile`` runs on this simulator's built functions (as many segments)."""
        return profile.n_segments == self.profile.n_segments

    # ------------------------------------------------------------- state maps
    def initial_state(self) -> np.ndarray:
        """Steady state before the command: rigid driveline motion, the free gear dragged by clutch 2.

        Solved once per simulator (it depends only on the parameters); each call returns a copy.
        """
        if self._x0 is None:
            self._x0 = self._steady_state()
        return self._x0.copy()

    def _steady_state(self) -> np.ndarray:
        st = self.stages["free_fly_1"]
        m = st.model
        p = m.p0.copy()
        n = len(m.coordinates)
        op = self.params.operating_point
        # two rigid motions: the driveline, and the free gear branch turned only by clutch drag
        lash_free = lash_free_parameters(m)
        K = np.asarray(stiffness_jacobian(m)(np.zeros(m.nx), np.zeros(m.nu), lash_free))
        i_sleeve = m.coordinate_of("sleeve")[0]
        rot = [i for i in range(n) if i != i_sleeve]  # the sleeve rests on its detent, apart from the rotation
        null = np.zeros((n, 2))
        null[rot] = np.linalg.svd(K[np.ix_(rot, rot)])[2][-2:].T
        iT, iC2 = m.coordinate_of("T")[0], m.coordinate_of("C2")[0]
        # combinations with (T, C2) components (1, 0) and (0, 1)
        coef = np.linalg.solve(null[[iT, iC2], :], np.eye(2))
        r_drive, r_branch = null @ coef[:, 0], null @ coef[:, 1]
        for r in (r_drive, r_branch):
            r[np.abs(r) < 1e-9 * np.abs(r).max()] = 0.0
        r_drive /= m.coordinate_of("T")[1]
        z_init = {"valve_apply.opening": 0.0, "chamber_A.pressure": 0.0, "chamber_B.pressure": 0.0,
                  "cone.film": self.params.synchronizer.film_contact}
        zi = np.array([z_init[s.name] for s in m.internal])
        u0 = np.asarray(st.u_fn(0.0, 0.0, self.profile.values())).ravel()
        u0[m.input_names.index("p_L")] = 0.0
        # unknowns: positions (n), branch speed, driveline acceleration; gauges theta_T = theta_C2 = 0
        zsym = ca.SX.sym("z", n + 2)
        qd = op.vehicle_speed * r_drive + zsym[n] * r_branch
        xs = ca.vertcat(zsym[:n], qd, zi)
        acc = m.f(xs, u0, m.p_sym)[n:2 * n]
        res = ca.vertcat(acc - zsym[n + 1] * r_drive, zsym[iT], zsym[iC2])
        res = ca.vertcat(res[:i_sleeve], res[i_sleeve + 1:])  # sleeve: held by detent at x = 0 below
        newton = ca.Function("ss", [zsym, m.p_sym], [res, ca.jacobian(res, zsym)])
        w_engine = op.vehicle_speed * r_drive[m.coordinate_of("D")[0]]
        zk = np.zeros(n + 2)
        zk[n] = w_engine
        keep = [i for i in range(n + 2) if i != i_sleeve]

        def solve(pv, zk, iters=30):
            for _ in range(iters):
                rk, J = (np.asarray(v) for v in newton(zk, pv))
                step = np.linalg.lstsq(J[:, keep], rk.ravel(), rcond=None)[0]
                zk = zk.copy()
                zk[keep] -= step
                if np.max(np.abs(step)) < 1e-13 * (1 + np.max(np.abs(zk))):
                    return zk
            raise SolverError("initial steady state did not converge; check the clutch-2 drag and losses")

        zk = solve(lash_free, zk)
        if np.any(lash_free != p):
            # scale the twists until every lash is closed on its loaded side, then solve on that branch
            zk = zk.copy()
            zk[:n] *= 1e4
            zk = solve(p, zk)
        x0 = np.concatenate([zk[:n], op.vehicle_speed * r_drive + zk[n] * r_branch, zi])
        x0[i_sleeve] = 0.0
        return x0

    @staticmethod
    def transfer(old: Model, x_old, p_old, new: Model, p_new) -> tuple[np.ndarray, float]:
        """Carry a state into another stage model; returns the new state and the kinetic energy lost [J]."""
        theta, omega = (np.asarray(v).ravel() for v in old.body_motion(x_old, p_old))
        th, om = dict(zip(old.body_names, theta)), dict(zip(old.body_names, omega))
        J = dict(zip(new.body_names, np.asarray(new.body_inertia(p_new)).ravel()))
        n = len(new.coordinates)
        x = np.zeros(new.nx)
        for i, c in enumerate(new.coordinates):
            x[i] = th[c.name]  # the root body's position (ratio 1, offset 0)
            num = sum(J[b] * s * om[b] for b, s in c.members.items())
            den = sum(J[b] * s * s for b, s in c.members.items())
            x[n + i] = num / den
        zold = {s.name: x_old[2 * len(old.coordinates) + k] for k, s in enumerate(old.internal)}
        for k, s in enumerate(new.internal):
            x[2 * n + k] = zold.get(s.name, np.nan)
        ke_old = float(old.energy(x_old, np.zeros(old.nu), p_old)[0])
        ke_new = float(new.energy(x, np.zeros(new.nu), p_new)[0])
        return x, ke_old - ke_new

    # --------------------------------------------------------------- running
    def run(self, chamfer: int = +1, progress=None, profile: Profile | None = None) -> Result:
        """Simulate one engagement from the pressure command (t = 0) to ``post_lockup`` after lock-up.

        Parameters
        ----------
        chamfer : +1 or -1
            Chamfer alignment: which dog-chamfer face the sleeve meets (the paper's lambda).
        progress : callable(t_s, stage) or None
            Called after each integration chunk.
        profile : Profile, optional
            Another line-pressure profile for this run (default: the simulator's). Its
            values are parameters of the built stage functions, so any profile with as
            many segments runs without a rebuild (:meth:`accepts`).
        """
        if chamfer not in (+1, -1):
            raise InputError(f"chamfer alignment must be + or -, got {chamfer!r}")
        profile = self.profile if profile is None else profile
        if not self.accepts(profile):
            raise InputError(f"{profile.source}: a profile of {profile.n_segments} segment(s) needs its own simulator;"
                             f" this one was built for {self.profile.n_segments}")
        check_limit(profile, self.params.actuator.p_max)
        o = self.opts
        for each in self.stages.values():
            each.integ.reset()
        x = self.initial_state()
        stage = "free_fly_1"
        st = self.stages[stage]
        sp = {**STAGE_PARAMETERS, "stage.dog_side": float(chamfer)}
        p = self._with_stage_params(st.model, sp)  # the model's parameters
        q = profile.values()
        pp = np.concatenate([p, q])  # what the stage functions take: the model's, then the profile's values
        t, ts, ys, stages, events = 0.0, [], [], [], []
        quad = np.zeros(3)
        lockup = {}
        start = {"name": stage, "start_s": 0.0}
        t_end = None
        e_start = float(sum(np.asarray(st.model.energy(x, np.zeros(st.model.nu), p)[:2]).ravel()))
        impact_loss = release_loss = 0.0
        breaks = profile.breakpoints()
        ts.append(np.array([0.0]))
        ys.append(st.outputs(x.reshape(-1, 1), pp, np.zeros(1), 0.0))
        names = st.out_names
        while True:
            horizon = (t_end if t_end is not None else o.t_max) - t
            if horizon <= 1e-15:
                break
            nb = min(st.chunk, max(1, int(math.ceil(horizon / o.dt_out - 1e-9))))
            nxt_break = next((b for b in breaks if b > t + 1e-15), None)
            try:
                X, Q = st.integ.grid(x, np.concatenate([pp, [t]]), nb)
                tg = t + o.dt_out * np.arange(1, nb + 1)
                if nxt_break is not None and nxt_break < tg[-1] - 1e-15:
                    # stop the chunk exactly at a profile breakpoint
                    k = int(np.searchsorted(tg, nxt_break))
                    xb, qb = st.integ.advance(x, np.concatenate([pp, [t]]), nxt_break - t)
                    X, Q = np.column_stack([X[:, :k], xb]), np.column_stack([Q[:, :k], qb])
                    tg = np.concatenate([tg[:k], [nxt_break]])
            except (RuntimeError, SolverError) as exc:
                raise SolverError(f"integration failed in stage {stage} after t = {t:.6f} s "
                                  f"({str(exc).splitlines()[0]}); try a looser --rtol/--atol or a smoother "
                                  "pressure profile") from None
            fired = None
            if st.indicators:
                G = st.g_batch(np.column_stack([x, X]), pp, np.concatenate([[0.0], tg - t]), t)
                if np.any(G[:, 0] <= 0):  # already past at the start of the stage
                    fired = (0, np.where(G[:, 0] <= 0)[0])
                else:
                    crossed = (G[:, :-1] > 0) & (G[:, 1:] <= 0)  # column k - 1: between samples k - 1 and k
                    first = np.flatnonzero(crossed.any(axis=0))
                    if first.size:
                        fired = (int(first[0]) + 1, np.where(crossed[:, first[0]])[0])
            if fired is None:
                self._store(ts, ys, st, X, pp, tg, t)
                quad += Q[:, -1]
                x, t = X[:, -1], tg[-1]
                if progress:
                    progress(t, stage)
                continue
            k, which = fired
            x_prev = x if k <= 1 else X[:, k - 2]
            t_prev = t if k <= 1 else tg[k - 2]
            q_prev = np.zeros(3) if k <= 1 else Q[:, k - 2]
            if k == 0:
                t_ev, x_ev, q_ev, idx = t, x, np.zeros(3), int(which[0])
            else:
                t_ev, x_ev, q_ev, idx = self._locate(st, x_prev, pp, t, t_prev, tg[k - 1], which)
                q_ev = q_prev + q_ev
            if k > 1:
                self._store(ts, ys, st, X[:, :k - 1], pp, tg[:k - 1], t)
            self._store(ts, ys, st, x_ev.reshape(-1, 1), pp, np.array([t_ev]), t)
            quad += q_ev
            name, _, nxt = st.indicators[idx]
            events.append({"name": name, "t_s": t_ev, "from": stage, "to": nxt})
            if len(events) > o.max_events:
                raise SolverError(f"more than {o.max_events} stage changes by t = {t_ev:.6f} s (last: {stage} -> {nxt},"
                                  f" '{name}'): the stages chatter; check the synchronizer friction and geometry")
            stages.append({**start, "end_s": t_ev})
            # stage parameters from the state at the event
            th = dict(zip(st.model.body_names, np.asarray(st.model.body_motion(x_ev, p)[0]).ravel()))
            om = dict(zip(st.model.body_names, np.asarray(st.model.body_motion(x_ev, p)[1]).ravel()))
            if nxt == "cone_wiping":
                sp["stage.ring_anchor"] = th["R2"] - th["S2"]
                sp["stage.cone_sign"] = float(np.sign(om["P2"] - om["R2"]) or 1.0)
                sp["stage.ring_side"] = sp["stage.cone_sign"]
            elif nxt == "cone_lock":
                sp["stage.cone_offset"] = th["R2"] - th["P2"]
                # back on the lugs: exactly at the lug position, so that leaving them is a fresh crossing
                sp["stage.ring_offset"] = (sp["stage.ring_anchor"] if stage == "ring_unblocking"
                                           else th["R2"] - th["S2"])
            elif nxt == "blocking" and stage in ("cone_lock", "ring_unblocking"):
                # the cone breaks loose: it slides the way the other torques on the gear push it
                T = float(np.asarray(st.cone_torque_fn(x_ev, pp, 0.0, t_ev)).ravel()[0])
                sp["stage.cone_sign"] = -float(np.sign(T) or 1.0)
                sp["stage.ring_offset"] = th["R2"] - th["S2"]
            elif nxt == "free_fly_2":
                sp["stage.ring_offset"] = th["R2"] - th["S2"]
            elif nxt == "dog_indexing":
                sp["stage.dog_anchor"] = th["P2"] - th["S2"]
            elif nxt == "engaged":
                sp["stage.gear_offset"] = th["P2"] - th["S2"]
                lockup = {"t_s": t_ev, "slip_before_rad_s": om["P2"] - om["S2"]}
                t_end = t_ev + o.post_lockup
            new = self.stages[nxt]
            p_new = self._with_stage_params(new.model, sp)
            x_new, ke_loss = self.transfer(st.model, x_ev, p, new.model, p_new)
            z_defaults = {"cone.film": self.params.synchronizer.film_contact}
            for kk, s in enumerate(new.model.internal):
                if np.isnan(x_new[2 * len(new.model.coordinates) + kk]):
                    x_new[2 * len(new.model.coordinates) + kk] = z_defaults.get(s.name, 0.0)
            e_old = float(sum(np.asarray(st.model.energy(x_ev, np.zeros(st.model.nu), p)[:2]).ravel()))
            e_new = float(sum(np.asarray(new.model.energy(x_new, np.zeros(new.model.nu), p_new)[:2]).ravel()))
            impact_loss += ke_loss  # plastic impact where a coupling closes with relative speed
            release_loss += (e_old - e_new) - ke_loss  # elastic energy of a contact that the new stage drops
            if nxt == "engaged":
                lockup.update(self._impulse(st.model, x_ev, p, new.model, x_new, p_new, ke_loss))
            stage, st, x, p, t = nxt, new, x_new, p_new, t_ev
            pp = np.concatenate([p, q])
            start = {"name": stage, "start_s": t_ev}
            self._store(ts, ys, st, x.reshape(-1, 1), pp, np.array([t]), t)
            if progress:
                progress(t, stage)
        if not lockup:
            raise SolverError(f"no full engagement within t_max = {o.t_max:g} s (last stage {stage}); "
                              "raise the line pressure or check the synchronizer geometry")
        stages.append({**start, "end_s": t})
        e_end = float(sum(np.asarray(st.model.energy(x, np.zeros(st.model.nu), p)[:2]).ravel()))
        w_in, w_diss, e_fluid = quad
        balance = w_in - (w_diss + impact_loss + release_loss) - (e_end - e_start + e_fluid)
        audit = {"work_in_j": w_in, "dissipated_j": w_diss, "impact_loss_j": impact_loss,
                 "contact_release_j": release_loss,
                 "stored_change_j": e_end - e_start + e_fluid, "residual_j": balance,
                 "residual_rel": balance / max(abs(w_in), 1e-300)}
        t_all = np.concatenate(ts)
        Y = np.concatenate(ys, axis=1)
        signals = {n: Y[i] for i, n in enumerate(names)}
        units = {n: SIGNAL_UNITS.get(n, "rad/s" if n.startswith("omega_") else "rad") for n in names}
        units.update({"omega_sleeve": "m/s", "theta_sleeve": "m"})
        per_stage = {n: dict(s.integ.stats) for n, s in self.stages.items()}
        total = {k: sum(v[k] for v in per_stage.values()) for k in STAT_KEYS}
        return Result(self.params.name, self.variant, profile, chamfer, t_all, signals, units, stages, events,
                      lockup, audit, o, propshaft_bodies(self.params), self.rigid_ratios,
                      {"stages": per_stage, "total": total})

    def stage_parameters(self, stage: str, values: dict | None = None, profile: Profile | None = None) -> np.ndarray:
        """The parameter vector the functions of ``stage`` take.

        The model's parameters (with the stage parameters in ``values`` set), then
        :meth:`Profile.values` of ``profile`` (default: the simulator's).
        """
        m = self.stages[stage].model
        return np.concatenate([self._with_stage_params(m, values or {}), (profile or self.profile).values()])

    @staticmethod
    def _with_stage_params(m: Model, values: dict) -> np.ndarray:
        p = m.p0.copy()
        for name, v in values.items():
            p[m.p_names.index(name)] = v
        return p

    def _store(self, ts, ys, st, X, p, tg, t0):
        Y = st.outputs(X, p, np.asarray(tg, float) - t0, t0)
        ts.append(np.asarray(tg, float))
        ys.append(Y)

    def _locate(self, st, x_prev, p, t_chunk, t_prev, t_next, which):
        """Earliest zero of the fired indicators in (t_prev, t_next] by Brent's method."""

        def state_at(h):
            if h <= 0:
                return x_prev, np.zeros(3)
            return st.integ.advance(x_prev, np.concatenate([p, [t_prev]]), h)

        def g(h, i):
            xh, _ = state_at(h)
            return float(st.g_one(xh.reshape(-1, 1), p, np.zeros(1), t_prev + h)[i, 0])

        H = t_next - t_prev
        best = None
        for i in which:
            if g(H, i) > 0:
                continue
            h = brentq(g, 0.0, H, args=(i,), xtol=self.opts.event_tol, maxiter=200) if g(0.0, i) > 0 else 0.0
            if best is None or h < best[0]:
                best = (h, int(i))
        if best is None:
            # a grazing crossing: the one-step re-integration lands a hair on the positive side;
            # take the grid's word and place the event at the grid point
            return (t_next, *state_at(H), int(which[0]))
        h, i = best
        # the state just past the zero so that the indicator is <= 0 in the new stage's eyes
        h = min(H, h + self.opts.event_tol)
        xh, qh = state_at(h)
        return t_prev + h, xh, qh, i

    @staticmethod
    def _impulse(old, x_old, p_old, new, x_new, p_new, ke_loss) -> dict:
        """Lock-up impulse of the gear side, referred to the synchronizer [N m s]."""
        i, s_p2 = old.coordinate_of("P2")
        J = dict(zip(old.body_names, np.asarray(old.body_inertia(p_old)).ravel()))
        members = old.coordinates[i].members
        j_eq = sum(J[b] * (s / s_p2) ** 2 for b, s in members.items())
        w_before = float(np.asarray(old.body_motion(x_old, p_old)[1]).ravel()[old.body_names.index("P2")])
        w_after = float(np.asarray(new.body_motion(x_new, p_new)[1]).ravel()[new.body_names.index("P2")])
        return {"impulse_nms": abs(j_eq * (w_after - w_before)), "gear_side_inertia_kgm2": j_eq,
                "impact_energy_loss_j": ke_loss}


def simulate(params: PowertrainParams, profile: Profile, variant: str = "no-backlash", chamfer: int = +1,
             options: Options | None = None, progress=None) -> Result:
    """Simulate one synchronizer-2 engagement; see :class:`Simulator`."""
    return Simulator(params, profile, variant, options).run(chamfer, progress)
