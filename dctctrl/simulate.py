"""Hybrid simulation of a synchronizer engagement: chained per-stage CasADi integrations.

One entry point, :class:`Simulator` (and :func:`simulate` for one run). The stages,
their guards, resets and state transfers are the table of :mod:`dctctrl.stages`;
this module adds the numerics and runs the table:

* per stage, :class:`_StageFunctions`: the stage's functions with the line-pressure
  profile substituted for the input ``p_L`` (the profile's values are parameters,
  so one build serves every profile of the same shape), its CVODES integrators and
  batched guard and output evaluations;
* :func:`dctctrl.events.integrate_chunk` integrates a stage on the output grid to
  its first located guard crossing;
* :class:`EnergyAudit` accumulates the energy balance, :class:`Recorder` the
  trajectory;
* :meth:`Simulator.run` loops: integrate, and at an event follow the stage table's
  edge (reset, transfer) into the next stage.

Guards decrease through zero at their event (the direction CVODES-style root
finding reports reliably).
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from dctctrl import integrators, measures, metrics
from dctctrl.assembly import Model
from dctctrl.components.hydraulics import regulated_line_pressure
from dctctrl.errors import InputError, SolverError
from dctctrl.exact import ExactStage
from dctctrl.events import EventLocator, OutputGrid, integrate_chunk
from dctctrl.integrators import STAT_KEYS, Batched, Cvodes, StageODE
from dctctrl.linear import lash_free_parameters, rigid_body_pattern, stiffness_jacobian
from dctctrl.params import PowertrainParams, flat, to_dict
from dctctrl.powertrain import VARIANTS, build, propshaft_bodies
from dctctrl.profiles import EventScheduled, Profile, check_limit
from dctctrl.schedule import Detector
from dctctrl.stages import FINAL_STAGE, Stage, StageTable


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
    integrator : the stages' integrator: :class:`dctctrl.integrators.Cvodes`,
        :class:`dctctrl.sundials.SundialsCvodes` or :class:`dctctrl.integrators.Scipy`; ``None``
        (default): :func:`dctctrl.integrators.default_integrator`, the SUNDIALS loop in C for
        compiled stage functions where the system's SUNDIALS is, CasADi's CVODES otherwise.
    max_events : stop with an error after this many stage changes. Repeated stick-slip at a
        low pressure is physical and may take a few hundred; see also ``zeno_events``.
    zeno_events : stop with an error ("the stages chatter") when this many consecutive stage
        changes happen within ``zeno_window`` [s] of simulated time.
    engaged : how the engaged stage (after full engagement) is integrated: ``"exact"`` (the
        default, :class:`dctctrl.exact.ExactStage`: the driveline propagated exactly as a
        piecewise-affine system between contact events, by a grid loop in C where a C compiler
        is, ``integrator`` on the decoupled actuator alone), ``"exact-python"`` (the same with
        the grid loop in Python) or ``"cvodes"`` (the stage ODE through ``integrator``).
    compiled : run the stage functions (CVODES right-hand side, Jacobian and quadratures,
        indicators, outputs) as C compiled once per machine (:func:`dctctrl.integrators.compiled`),
        about 2x faster runs after 15-20 s of compiling the first time a model variant is simulated
        on a machine (the profile's values are parameters, not code). On CasADi's CVODES the
        results are the same to the bit; where the system's SUNDIALS is, the default integrator
        is then its loop in C (:func:`dctctrl.integrators.stage_loop`), which agrees to the
        solver's tolerance.
    """

    rtol: float = 1e-8
    atol: float = 1e-10
    dt_out: float = 1e-5
    chunk: int = 200
    post_lockup: float = 0.11
    t_max: float = 1.0
    event_tol: float = 1e-12
    integrator: object = None  # a method from dctctrl.integrators; None: Cvodes()
    max_events: int = 20000
    zeno_events: int = 40
    zeno_window: float = 1e-6
    compiled: bool = False
    engaged: str = "exact"

    def __post_init__(self):
        if self.engaged not in ENGAGED_METHODS:
            raise InputError(f"engaged-stage method must be one of {', '.join(ENGAGED_METHODS)}, got {self.engaged!r}")


#: Ways of integrating the engaged stage (:attr:`Options.engaged`).
ENGAGED_METHODS = ("exact", "exact-python", "cvodes")


@dataclass
class Result:
    """A simulated engagement: named signals on one time base, stages, events and audit.

    The engagement measures (engagement time, lock-up impulse, second-bump ratio,
    clonk, jerk) are defined once, in :mod:`dctctrl.measures`; the methods here
    call it.
    """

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
    #: solver counters of this run (:data:`dctctrl.integrators.STAT_KEYS`) per stage and in total; per stage
    #: also ``loop_wall_s`` and ``loop_cpu_s``, the wall and CPU time [s] of the stage's chunks (integration,
    #: event location and recorded outputs)
    solver_stats: dict = field(default_factory=dict)
    #: wheel rolling radius [m] (the vehicle speed of the jerk measure)
    wheel_radius_m: float | None = None
    #: one entry per event, in order: ``{"source", "guard", "target", "t_s", "x", "p", "u", "x_next",
    #: "p_next"}``, the states and stage parameter vectors either side of the transfer (the
    #: optimiser's warm start and the lock-up state of the clonk Gramian)
    transitions: list = field(default_factory=list)
    #: an event-scheduled command's detections (:attr:`dctctrl.schedule.Detector.log`); empty for any other
    schedule: list = field(default_factory=list)

    @property
    def engagement_time_s(self) -> float:
        return measures.engagement_time_s(self)

    def stage_window(self, *names) -> tuple[float, float]:
        return metrics.stage_window(self.stages, *names)

    def lockup_impulse_nms(self) -> float:
        """Angular impulse through the dog teeth at lock-up [N m s] (:func:`dctctrl.measures.lockup_impulse_nms`)."""
        return measures.lockup_impulse_nms(self)

    def second_bump_ratio(self) -> float | None:
        """Peak sleeve axial force in dog indexing over the peak in blocking, or ``None``
        (:func:`dctctrl.measures.second_bump_ratio`)."""
        return measures.second_bump_ratio(self)

    def clonk(self) -> metrics.Clonk:
        """The clonk metric of BRIEF section 4 on the propshaft element speeds."""
        return measures.clonk(self)

    def measures(self) -> measures.Measures:
        """Every engagement measure of this run (:func:`dctctrl.measures.engagement_measures`)."""
        return measures.engagement_measures(self)

    def summary(self) -> dict:
        """The JSON contract of ``dctctrl simulate``."""
        m = self.measures()
        return {
            "model": self.model, "variant": self.variant, "pressure_pa": self.profile.max_pressure(),
            "profile": self.profile.to_dict(), "chamfer": "+" if self.chamfer > 0 else "-",
            "engagement_time_s": m.engagement_time_s,
            "stages": [{"name": s["name"], "start_s": float(s["start_s"]), "end_s": float(s["end_s"])}
                       for s in self.stages],
            "events": [{**e, "t_s": float(e["t_s"])} for e in self.events],
            "lockup_impulse_nms": m.lockup_impulse_nms,
            "slip_at_lockup_rad_s": m.slip_at_lockup_rad_s,
            "second_bump_ratio": m.second_bump_ratio,
            "jerk_peak_m_s3": m.jerk_peak_m_s3,
            "clonk": {"elements_rad_s": [float(v) for v in m.clonk.elements_rad_s],
                      "max_rad_s": float(m.clonk.max_rad_s)},
            "schedule": [dict(d) for d in self.schedule],
            "energy_audit": {k: float(v) for k, v in self.audit.items()},
            "solver": {"rtol": self.options.rtol, "atol": self.options.atol, "dt_out_s": self.options.dt_out},
        }


class _StageFunctions:
    """A stage's functions with the profile substituted, its integrators, guards and output map.

    Every function takes ``(x, pv, t, t0)``: the state, the stage parameters ``pv``
    (the stage table's parameter vector, then the profile's values), the time since
    ``t0`` and ``t0`` [s].
    """

    def __init__(self, stage: Stage, profile: Profile, throttle: float, opts: Options):
        self.name, self.stage = stage.name, stage
        self.model = m = stage.model
        t, t0 = ca.SX.sym("t"), ca.SX.sym("t0")
        # the profile's values are parameters: one build serves every profile with as many segments
        q = ca.SX.sym("q", profile.n_values)
        pv = ca.vertcat(m.p_sym, q)
        u_of = {"throttle": throttle, "T_e": 0.0, "p_L": line_pressure(m, profile, t0 + t, q)}
        u = ca.vertcat(*[u_of[n] for n in m.input_names])
        self.u_fn = ca.Function("u", [t, t0, q, m.p_sym], [u])
        xdot = ca.substitute(m.xdot_expr, m.u_sym, u)
        _, _, diss, pin = (ca.substitute(e, m.u_sym, u) for e in m.energy(m.x_sym, m.u_sym, m.p_sym))
        stored = ca.substitute(m.stored_power(m.x_sym, m.u_sym, m.p_sym), m.u_sym, u)
        self.has_guards = bool(stage.guards)
        # a stage without guards runs in one call: no solver restarts
        self.chunk = opts.chunk if self.has_guards else int(math.ceil(opts.post_lockup / opts.dt_out))
        guards = ca.substitute(ca.vertcat(ca.SX(0, 1), *[g.expr for g in stage.guards]), m.u_sym, u)
        ode = StageODE(stage.name, m.x_sym, ca.vertcat(pv, t0), t, xdot, ca.vertcat(pin, diss, stored), guards)
        integrator = opts.integrator or integrators.default_integrator(opts.compiled)
        if stage.name == FINAL_STAGE and opts.engaged != "cvodes":
            kernel = "python" if opts.engaged == "exact-python" else "auto"
            self.integ = ExactStage(m, ode, opts.dt_out, self.chunk, opts.rtol, opts.atol, compiled=opts.compiled,
                                    event_tol=opts.event_tol, kernel=kernel, integrator=integrator)
        else:
            self.integ = integrator.build(ode, opts.dt_out, self.chunk, opts.rtol, opts.atol, compiled=opts.compiled)
        args = [m.x_sym, pv, t, t0]
        self.g = ca.Function("g", args, [guards])
        self.out_names = stage.output_names
        out = ca.substitute(stage.output_expr, m.u_sym, u)
        # the definition of every output signal; the simulator evaluates it through ``outputs``
        self.out = ca.Function("out", args, [out])
        self._scaled, self._nonlinear, self._scaled_col, a, c = _state_terms(out, m.x_sym, ca.vertcat(t, t0))
        self.scaled = ca.Function("out_scaled", [pv], [a, c])
        self._scaled_p = None  # (pv, a, c) of the last parameter vector seen
        # block maps: guards on a chunk, on Brent's single samples, and the CasADi-side outputs
        maps = {}
        if self.has_guards:
            maps["g"], maps["g_one"] = Batched.block_map(self.g, 256), Batched.block_map(self.g, 1)
        if self._nonlinear:
            maps["out"] = Batched.block_map(ca.Function("out_nonlinear", args, [out[self._nonlinear]]), 256)
        if opts.compiled and maps:
            maps = dict(zip(maps, integrators.compiled(*maps.values())))  # one library per stage
        self.g_batch, self.g_one, self.nonlinear = (Batched(maps[k]) if k in maps else None
                                                    for k in ("g", "g_one", "out"))

    def outputs(self, X, pv, tau, t0) -> np.ndarray:
        """Every output signal (rows in ``out_names`` order) on the columns of ``X``.

        Parameters
        ----------
        X : (nx, n) array
            States [SI units of the coordinates].
        pv : (np + nq,) array
            The stage parameters: the stage table's, then the profile's values.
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
        if self._scaled_p is None or not np.array_equal(self._scaled_p[0], pv):
            self._scaled_p = (pv.copy(), *(np.asarray(v).ravel() for v in self.scaled(pv)))
        _, a, c = self._scaled_p
        Y = np.empty((len(self.out_names), X.shape[1]))
        Y[self._scaled] = a[:, None] * X[self._scaled_col] + c[:, None]
        if self._nonlinear:
            Y[self._nonlinear] = self.nonlinear(X, pv, tau, t0)
        return Y

    def inputs(self, t: float, q: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The input vector ``u`` at time ``t`` [s] of the profile with values ``q``, stage parameters ``p``."""
        return np.asarray(self.u_fn(0.0, t, q, p)).ravel()


def line_pressure(m: Model, profile: Profile, t, q):
    """The line pressure ``p_L`` [Pa] the actuator receives at time ``t`` [s] since the command.

    The profile with values ``q`` on the command's clock ``t - actuator.command_delay``,
    through the regulator's static error (:func:`dctctrl.components.hydraulics.regulated_line_pressure`);
    all three are parameters of ``m``, so one build serves every regulator and timing.
    """
    P = dict(zip(m.p_names, ca.vertsplit(m.p_sym)))
    command = profile.expr(t - P["actuator.command_delay"], q)
    return regulated_line_pressure(command, P["actuator.regulator_gain"], P["actuator.regulator_offset"])


#: Parameters whose values a build takes as numbers, not symbols: a simulator runs other parameter sets
#: (:meth:`Simulator.run` with ``params``) only where these and every non-scalar field agree.
BUILT_IN = ("operating_point.throttle", "gear1.ratio", "gear2.ratio", "final_drive.ratio_1", "final_drive.ratio_2")


def _structure(params: PowertrainParams) -> dict:
    """What a build fixes: every field but the scalar floats, and the :data:`BUILT_IN` values."""
    fixed = {f"{s}.{k}": v for s, sec in to_dict(params).items() for k, v in sec.items() if not isinstance(v, float)}
    values = flat(params)
    return {**fixed, **{n: values[n] for n in BUILT_IN}}


def structure_key(params: PowertrainParams) -> str:
    """What a build fixes (:meth:`Simulator.check_structure`) as a string: parameter sets with equal keys
    run on one simulator."""
    return repr(sorted(_structure(params).items()))


def kept(cache: OrderedDict, key, size: int, build, fits=None):
    """The value of ``key`` in the least-recently-used ``cache`` (if ``fits(value)``, where given), else
    ``build()``, kept there under ``key``; at most ``size`` are kept."""
    if key not in cache or (fits is not None and not fits(cache[key])):
        cache[key] = build()
    cache.move_to_end(key)
    while len(cache) > size:
        cache.popitem(last=False)
    return cache[key]


#: Stage tables by structure and variant (:func:`stage_table`), least recently used last out.
_TABLES: OrderedDict = OrderedDict()


def stage_table(params: PowertrainParams, variant: str) -> StageTable:
    """The :class:`~dctctrl.stages.StageTable` of ``params`` and ``variant``.

    Assembling the stages' models takes most of a second. A table's functions take
    every parameter but :data:`BUILT_IN` as a symbol, so one assembly serves every
    parameter set of the same :func:`structure_key`: a simulator for another profile
    shape, or another parameter set of the same structure, reuses it
    (:meth:`~dctctrl.stages.StageTable.for_params`).
    """
    return kept(_TABLES, (structure_key(params), variant), 6, lambda: StageTable(params, variant)).for_params(params)


def _state_term(e: ca.SX, x: ca.SX, index: dict, free: ca.SX):
    """``(j, a, c)`` with ``e`` computed as ``a * x[j] + c`` in the same rounding, or ``None``.

    ``index`` maps the name of each state symbol ``x[j]`` to ``j``. ``a`` and ``c``
    must not depend on ``free`` (the state and time). Only the
    literal forms ``x``, ``-x``, ``2x``, ``a*x`` (either order), each plus or minus
    ``c`` (either order), are accepted: a sign flip is exact, so ``c - a*x`` is
    ``(-a)*x + c`` bit for bit. Any other shape is left to CasADi.
    """
    def scaled(m):
        if m.is_symbolic():
            k = index.get(m.name())  # names are not unique (the profile's values are q_0, q_1, ...): check
            return None if k is None or not ca.is_equal(m, x[k]) else (k, ca.SX(1))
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
    index = {x[k].name(): k for k in range(x.numel())}
    rows, rest, cols, a, c = [], [], [], [], []
    for i in range(expr.numel()):
        hit = _state_term(expr[i], x, index, free)
        if hit is None:
            rest.append(i)
            continue
        rows.append(i)
        cols.append(hit[0])
        a.append(hit[1])
        c.append(hit[2])
    return rows, rest, cols, ca.vertcat(ca.SX(0, 1), *a), ca.vertcat(ca.SX(0, 1), *c)


def _mechanical_energy(m: Model, x, p) -> float:
    """Kinetic plus potential energy [J] of model ``m`` in state ``x``."""
    kinetic, potential = (float(v) for v in m.energy(x, np.zeros(m.nu), p)[:2])
    return kinetic + potential


def _kinetic_energy(m: Model, x, p) -> float:
    return float(m.energy(x, np.zeros(m.nu), p)[0])


class EnergyAudit:
    """The energy balance of one run, accumulated stage by stage.

    ``work_in - (dissipated + impact_loss + contact_release) = stored_change``, where
    the stored change counts the mechanical energy and the compressed oil. Within a
    stage the integrator's quadratures give the work and the dissipation; at a
    transition the kinetic energy lost in a plastic impact and the elastic energy of a
    contact that the new stage drops are booked apart.
    """

    def __init__(self, m: Model, x, p):
        self.e_start = _mechanical_energy(m, x, p)
        self.quad = np.zeros(3)  # input work, dissipation, stored oil energy [J]
        self.impact_loss = self.release_loss = 0.0

    def integrated(self, quad: np.ndarray) -> None:
        """Add a chunk's quadratures."""
        self.quad += quad

    def transition(self, old: Model, x_old, p_old, new: Model, x_new, p_new) -> float:
        """Book a stage change; returns the kinetic energy the impact lost [J]."""
        ke_loss = _kinetic_energy(old, x_old, p_old) - _kinetic_energy(new, x_new, p_new)
        total_loss = _mechanical_energy(old, x_old, p_old) - _mechanical_energy(new, x_new, p_new)
        self.impact_loss += ke_loss  # plastic impact where a coupling closes with relative speed
        self.release_loss += total_loss - ke_loss  # elastic energy of a contact that the new stage drops
        return ke_loss

    def close(self, m: Model, x, p) -> dict:
        """The audit at the end of the run (``residual_rel``: residual over the input work)."""
        w_in, w_diss, e_fluid = self.quad
        stored = _mechanical_energy(m, x, p) - self.e_start + e_fluid
        balance = w_in - (w_diss + self.impact_loss + self.release_loss) - stored
        return {"work_in_j": w_in, "dissipated_j": w_diss, "impact_loss_j": self.impact_loss,
                "contact_release_j": self.release_loss, "stored_change_j": stored, "residual_j": balance,
                "residual_rel": balance / max(abs(w_in), 1e-300)}


class Recorder:
    """The trajectory of one run: output signals on one time base, stage by stage."""

    def __init__(self, out_names: list[str]):
        self.names, self._t, self._y = out_names, [], []

    def add(self, fns: _StageFunctions, X, pv, t, t0: float) -> None:
        """Record the states ``X`` at times ``t`` [s] of a chunk that started at ``t0``."""
        t = np.asarray(t, float)
        self._t.append(t)
        self._y.append(fns.outputs(X, pv, t - t0, t0))

    def signals(self) -> tuple[np.ndarray, dict]:
        Y = np.concatenate(self._y, axis=1)
        return np.concatenate(self._t), {n: Y[i] for i, n in enumerate(self.names)}


@dataclass
class _Run:
    """Where a run is: stage, state, stage parameters, time."""

    stage: str
    x: np.ndarray
    params: np.ndarray  # the stage table's parameter vector
    t: float
    t_end: float
    stages: list = field(default_factory=list)
    events: list = field(default_factory=list)
    lockup: dict = field(default_factory=dict)
    stage_start: float = 0.0
    transitions: list = field(default_factory=list)


class Simulator:
    """Builds the stage functions of one parameter set, variant and profile shape once; runs engagements.

    Attributes
    ----------
    table : :class:`dctctrl.stages.StageTable`
        The hybrid description that :meth:`run` follows.
    stages : dict
        Stage name -> :class:`_StageFunctions` (the numerics of that stage).
    """

    def __init__(self, params: PowertrainParams, profile: Profile, variant: str = "no-backlash",
                 options: Options | None = None):
        if variant not in VARIANTS:
            raise InputError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
        self.params, self.profile, self.variant = params, profile, variant
        check_limit(profile, self.params.actuator.p_max)
        self.opts = options or Options()
        self.table = stage_table(params, variant)
        throttle = params.operating_point.throttle
        self.stages = {n: _StageFunctions(st, profile, throttle, self.opts) for n, st in self.table.stages.items()}
        self.locator = EventLocator(self.opts.event_tol)
        # rigid-body speed ratio of each propshaft element to the wheel (for the clonk metric)
        ref = build(params, variant)
        r = rigid_body_pattern(ref)
        self.rigid_ratios = {b: ref.coordinate_of(b)[1] * r[ref.coordinate_of(b)[0]] for b in propshaft_bodies(params)}
        self._structure = _structure(params)
        self._x0 = {}  # the steady initial state of each parameter vector run so far (a few)

    def accepts(self, profile: Profile) -> bool:
        """Whether ``profile`` runs on this simulator's built functions (as many segments)."""
        return profile.n_segments == self.profile.n_segments

    def stage_parameters(self, stage: str, values: dict | None = None, profile: Profile | None = None) -> np.ndarray:
        """The parameter vector the functions of ``stage`` take.

        The stage table's parameters (with the stage parameters in ``values`` set), then
        :meth:`Profile.values` of ``profile`` (default: the simulator's). Every stage
        takes the same vector.
        """
        return np.concatenate([self.table.parameters(values), (profile or self.profile).values()])

    # ------------------------------------------------------------- state maps
    def initial_state(self, params: PowertrainParams | None = None) -> np.ndarray:
        """Steady state before the command: rigid driveline motion, the free gear dragged by clutch 2.

        Solved once per parameter set (it depends only on the parameters: ``params``, default
        the simulator's); each call returns a copy.
        """
        params = self.params if params is None else params
        return self._initial_state(params, self.table.vector_of(params))

    def _initial_state(self, params: PowertrainParams, base: np.ndarray) -> np.ndarray:
        """:meth:`initial_state` of ``params``, whose stage parameter vector is ``base``."""
        key = base.tobytes()  # the parameter vector, not the object: equal sets share their state
        if key not in self._x0:
            if len(self._x0) >= 8:
                self._x0.pop(next(iter(self._x0)))
            self._x0[key] = _steady_state(self.stages[self.table.initial], params, self.profile, base)
        return self._x0[key].copy()

    def check_structure(self, params: PowertrainParams) -> None:
        """Raise :class:`InputError` unless ``params`` runs on this simulator's build (:data:`BUILT_IN`)."""
        other = _structure(params)
        for name, value in self._structure.items():
            if other[name] != value:
                raise InputError(f"{params.source}: {name} differs from the simulator's parameter set "
                                 f"{self.params.source}; a different {name} needs its own simulator")

    def transfer(self, source: str, guard: str, x, params: np.ndarray, u=None) -> tuple[np.ndarray, np.ndarray]:
        """Follow the edge ``(source, guard)`` of the stage table: ``(x_next, params_next)``."""
        edge = self.table.edges[(source, guard)]
        u = np.zeros(self.table.stages[source].model.nu) if u is None else u
        p_next = np.asarray(edge.reset(x, u, params)).ravel()
        return np.asarray(edge.transfer(x, params, p_next)).ravel(), p_next

    # --------------------------------------------------------------- running
    def run(self, chamfer: int = +1, progress=None, profile: Profile | None = None,
            params: PowertrainParams | None = None) -> Result:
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
        params : PowertrainParams, optional
            Another parameter set for this run (default: the simulator's). Every scalar
            parameter is a symbol of the built functions, so any set of the same structure
            runs without a rebuild (:meth:`check_structure`).
        """
        if chamfer not in (+1, -1):
            raise InputError(f"chamfer alignment must be + or -, got {chamfer!r}")
        profile = self.profile if profile is None else profile
        if not self.accepts(profile):
            raise InputError(f"{profile.source}: a profile of {profile.n_segments} segment(s) needs its own simulator;"
                             f" this one was built for {self.profile.n_segments}")
        if params is None:
            params = self.params
        elif params is not self.params:
            self.check_structure(params)
        check_limit(profile, params.actuator.p_max)
        for each in self.stages.values():
            each.integ.reset()
        delay = params.actuator.command_delay
        detector = Detector(profile, delay) if isinstance(profile, EventScheduled) else None
        q = profile.values() if detector is None else detector.values()
        base = self.table.vector_of(params)
        run = _Run(self.table.initial, self._initial_state(params, base),
                   self.table.initial_parameters(chamfer, base), 0.0, self.opts.t_max)
        fns = self.stages[run.stage]
        audit = EnergyAudit(fns.model, run.x, run.params)
        recorder = Recorder(fns.out_names)
        recorder.add(fns, run.x.reshape(-1, 1), np.concatenate([run.params, q]), np.zeros(1), 0.0)
        grid = OutputGrid(self.opts.dt_out, tuple(b + delay for b in profile.breakpoints()))
        # wall and CPU time of each stage's chunks (integration, events and recorded outputs)
        loop = {n: {"loop_wall_s": 0.0, "loop_cpu_s": 0.0} for n in self.stages}
        while run.t_end - run.t > 1e-15:
            fns = self.stages[run.stage]
            if detector is not None:
                grid = OutputGrid(self.opts.dt_out, detector.breaks(run.t))
            pv = np.concatenate([run.params, q])
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                chunk = integrate_chunk(fns, run.x, pv, run.t, run.t_end, grid, self.locator)
            except (RuntimeError, SolverError) as exc:
                raise SolverError(f"integration failed in stage {run.stage} after t = {run.t:.6f} s "
                                  f"({str(exc).splitlines()[0]}); try a looser --rtol/--atol or a smoother "
                                  "pressure profile") from None
            recorder.add(fns, chunk.X, pv, chunk.t, chunk.t0)
            loop[run.stage]["loop_wall_s"] += time.perf_counter() - w0
            loop[run.stage]["loop_cpu_s"] += time.process_time() - c0
            audit.integrated(chunk.quad)
            run.x, run.t = chunk.X[:, -1], float(chunk.t[-1])
            if chunk.guard is not None:
                self._switch(run, chunk.guard, q, audit)
                fns = self.stages[run.stage]
                recorder.add(fns, run.x.reshape(-1, 1), np.concatenate([run.params, q]), np.array([run.t]), run.t)
            if detector is not None and detector.pending is not None and detector.is_sample(run.t):
                pv = np.concatenate([run.params, q])
                value = fns.outputs(run.x.reshape(-1, 1), pv, np.zeros(1), run.t)[fns.out_names.index(
                    detector.signal), 0]
                if detector.observe(run.t, float(value)):
                    q = detector.values()
            if progress:
                progress(run.t, run.stage)
        if detector is not None:
            detector.check_complete()
        if not run.lockup:
            raise SolverError(f"no full engagement within t_max = {self.opts.t_max:g} s (last stage {run.stage}); "
                              "raise the line pressure or check the synchronizer geometry")
        run.stages.append({"name": run.stage, "start_s": run.stage_start, "end_s": run.t})
        t, signals = recorder.signals()
        units = self.stages[run.stage].stage.output_units
        per_stage = {n: dict(s.integ.stats) | loop[n] for n, s in self.stages.items()}
        total = {k: sum(v[k] for v in per_stage.values()) for k in STAT_KEYS}
        return Result(params.name, self.variant, profile, chamfer, t, signals,
                      {n: units[n] for n in recorder.names}, run.stages, run.events, run.lockup,
                      audit.close(self.stages[run.stage].model, run.x, run.params), self.opts,
                      propshaft_bodies(params), self.rigid_ratios, {"stages": per_stage, "total": total},
                      params.vehicle.wheel_radius, run.transitions, [] if detector is None else detector.log)

    def _switch(self, run: _Run, guard_index: int, q: np.ndarray, audit: EnergyAudit) -> None:
        """Follow the edge of the guard that fired: record the event, reset, transfer, audit."""
        edge = self.table.edge(run.stage, guard_index)
        run.events.append({"name": edge.guard, "t_s": run.t, "from": edge.source, "to": edge.target})
        self._check_chatter(run.events)
        run.stages.append({"name": run.stage, "start_s": run.stage_start, "end_s": run.t})
        old, new = self.table.stages[edge.source].model, self.table.stages[edge.target].model
        u = self.stages[edge.source].inputs(run.t, q, run.params)
        x_new, p_new = self.transfer(edge.source, edge.guard, run.x, run.params, u)
        ke_loss = audit.transition(old, run.x, run.params, new, x_new, p_new)
        run.transitions.append({"source": edge.source, "guard": edge.guard, "target": edge.target, "t_s": run.t,
                                "x": run.x.copy(), "p": run.params.copy(), "u": u, "x_next": x_new, "p_next": p_new})
        if edge.target == self.table.final:
            run.lockup = {"t_s": run.t, "slip_before_rad_s": _slip(old, run.x, run.params),
                          **_impulse(old, run.x, run.params, new, x_new, p_new, ke_loss)}
            run.t_end = run.t + self.opts.post_lockup
        run.stage, run.x, run.params, run.stage_start = edge.target, x_new, p_new, run.t

    def _check_chatter(self, events: list) -> None:
        o, e = self.opts, events[-1]
        burst = events[-o.zeno_events:]
        if len(burst) == o.zeno_events and e["t_s"] - burst[0]["t_s"] < o.zeno_window:
            count = f"{o.zeno_events} stage changes within {o.zeno_window:g} s"
        elif len(events) > o.max_events:
            count = f"more than {o.max_events} stage changes"
        else:
            return
        raise SolverError(f"{count} by t = {e['t_s']:.6f} s (last: {e['from']} -> {e['to']}, '{e['name']}'): the "
                          "stages chatter; check the synchronizer friction and geometry")


def _slip(m: Model, x, p) -> float:
    """Gear-to-hub slip ``omega_P2 - omega_S2`` [rad/s]."""
    omega = dict(zip(m.body_names, np.asarray(m.body_motion(x, p)[1]).ravel()))
    return omega["P2"] - omega["S2"]


def _impulse(old: Model, x_old, p_old, new: Model, x_new, p_new, ke_loss) -> dict:
    """Lock-up impulse of the gear side, referred to the synchronizer [N m s]."""
    i, s_p2 = old.coordinate_of("P2")
    J = dict(zip(old.body_names, np.asarray(old.body_inertia(p_old)).ravel()))
    j_eq = sum(J[b] * (s / s_p2) ** 2 for b, s in old.coordinates[i].members.items())
    w_before = float(np.asarray(old.body_motion(x_old, p_old)[1]).ravel()[old.body_names.index("P2")])
    w_after = float(np.asarray(new.body_motion(x_new, p_new)[1]).ravel()[new.body_names.index("P2")])
    return {"impulse_nms": abs(metrics.lockup_impulse(j_eq, w_after - w_before)), "gear_side_inertia_kgm2": j_eq,
            "impact_energy_loss_j": ke_loss}


def _steady_state(fns: _StageFunctions, params: PowertrainParams, profile: Profile, p: np.ndarray) -> np.ndarray:
    """The state before the command: rigid driveline motion, the free gear branch turned by clutch drag.

    ``p`` is the stage parameter vector of ``params``.
    """
    m = fns.model
    n = len(m.coordinates)
    op = params.operating_point
    lash_free = lash_free_parameters(m, p)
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
              "cone.film": params.synchronizer.film_contact}
    zi = np.array([z_init[s.name] for s in m.internal])
    u0 = np.asarray(fns.u_fn(0.0, 0.0, profile.values(), p)).ravel()
    u0[m.input_names.index("p_L")] = 0.0
    # unknowns: positions (n), branch speed, driveline acceleration; gauges theta_T = theta_C2 = 0
    zsym = ca.SX.sym("z", n + 2)
    xs = ca.vertcat(zsym[:n], op.vehicle_speed * r_drive + zsym[n] * r_branch, zi)
    acc = m.f(xs, u0, m.p_sym)[n:2 * n]
    res = ca.vertcat(acc - zsym[n + 1] * r_drive, zsym[iT], zsym[iC2])
    res = ca.vertcat(res[:i_sleeve], res[i_sleeve + 1:])  # sleeve: held by detent at x = 0 below
    newton = ca.Function("ss", [zsym, m.p_sym], [res, ca.jacobian(res, zsym)])
    zk = np.zeros(n + 2)
    zk[n] = op.vehicle_speed * r_drive[m.coordinate_of("D")[0]]
    zk = _newton(newton, lash_free, zk, [i for i in range(n + 2) if i != i_sleeve])
    if np.any(lash_free != p):
        # scale the twists until every lash is closed on its loaded side, then solve on that branch
        zk = zk.copy()
        zk[:n] *= 1e4
        zk = _newton(newton, p, zk, [i for i in range(n + 2) if i != i_sleeve])
    x0 = np.concatenate([zk[:n], op.vehicle_speed * r_drive + zk[n] * r_branch, zi])
    x0[i_sleeve] = 0.0
    return x0


def _newton(newton: ca.Function, pv, zk, keep, iters: int = 30) -> np.ndarray:
    for _ in range(iters):
        rk, J = (np.asarray(v) for v in newton(zk, pv))
        step = np.linalg.lstsq(J[:, keep], rk.ravel(), rcond=None)[0]
        zk = zk.copy()
        zk[keep] -= step
        if np.max(np.abs(step)) < 1e-13 * (1 + np.max(np.abs(zk))):
            return zk
    raise SolverError("initial steady state did not converge; check the clutch-2 drag and losses")


def simulate(params: PowertrainParams, profile: Profile, variant: str = "no-backlash", chamfer: int = +1,
             options: Options | None = None, progress=None) -> Result:
    """Simulate one synchronizer-2 engagement; see :class:`Simulator`."""
    return Simulator(params, profile, variant, options).run(chamfer, progress)


# calling the module runs the Python API's workflow of the same name (dctctrl.api.simulate)
from dctctrl.workflows import callable_module  # noqa: E402 - the module is complete here

callable_module(__name__)
