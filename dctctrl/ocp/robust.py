"""Robust design: a command family searched on a risk measure of the clonk over a scenario set.

The problem. Choose the parameters ``theta`` of a command family (:mod:`dctctrl.ocp.families`)
that minimise a risk measure (:class:`dctctrl.ocp.risk.RiskMeasure`) of the clonk [rad/s]
over ``S`` scenarios drawn from the parameter distribution (:mod:`dctctrl.spread`), on
one evaluation of the model (by default the backlash model with damped contacts),
subject to the ``time_quantile`` quantile of the engagement time over the scenarios
staying within ``max_time_s`` [s].

Why a derivative-free search. With backlash the engaged stage is piecewise smooth and
the clonk of one scenario is a rugged function of the command (contact sequences change
with it); the Gramian route of the nominal optimiser does not apply. The families have
eight parameters, so a covariance-matrix-adaptation evolution strategy (CMA-ES, the
maintained ``cma`` package) over the box of the family's bounds, scaled to [0, 1], is
cheap: each generation's commands run as one batch of ``popsize x S`` engagements on the
sweep's engine (local processes or a Dask cluster).

The scenarios are members ``first .. first + S - 1`` of the distribution's sample
(default ``first`` = 64 with seed 1): disjoint from the verification sample, members
``0 .. 63``, on which every design is judged afterwards.

The merit of a command is ``rho(clonk) + penalty * max(0, q_T / max_time - 1)`` where
``q_T`` is the time quantile; a scenario that fails (an event that never comes, a
solver failure) counts as infeasible (:data:`FAILED_MERIT`). The search starts from the
family's constant at the pressure of the bound, which meets it by construction, or, along a
front, from the shorter bound's design where that is better (:func:`front`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dctctrl import params as params_mod
from dctctrl import spread, sweep
from dctctrl.errors import InputError
from dctctrl.ocp import risk as risk_mod
from dctctrl.ocp.families import Family
from dctctrl.profiles import Profile

#: Members of the design scenarios (after the default verification sample ``0 .. 63``).
DESIGN_FIRST = 64
DESIGN_SCENARIOS = 12
#: Merit of a command for which a scenario failed [rad/s]: worse than any clonk seen.
FAILED_MERIT = 100.0
#: Merit per unit relative excess of the time quantile over the bound [rad/s].
TIME_PENALTY = 20.0
#: Relative excess of the time quantile over the bound that still meets it [-]. An engagement
#: time reproduces to a few 1e-6 between integration paths (the same command run as a constant
#: and as an event-scheduled one, whose sensor readings restart the integration), so a stricter
#: test would reject the family's constant, the start that meets its bound by construction.
TIME_RTOL = 1e-5


@dataclass(frozen=True)
class Scenarios:
    """The design scenarios: members of a distribution's sample, on one evaluation of a model.

    Attributes
    ----------
    params : PowertrainParams
        The nominal model, as loaded from its file.
    distribution : :class:`dctctrl.spread.Distribution`
    evaluation : str
        A key of :data:`dctctrl.spread.MODEL_VARIANTS`.
    n, first, seed : int
        Members ``first .. first + n - 1`` of ``seed``.
    rtol, atol : float
        The integrator's tolerances (default: a spread study's).
    """

    params: params_mod.PowertrainParams
    distribution: spread.Distribution
    evaluation: str = "backlash-damped"
    n: int = DESIGN_SCENARIOS
    first: int = DESIGN_FIRST
    seed: int = spread.DEFAULT_SEED
    compiled: bool = False
    rtol: float = spread.Plan.rtol
    atol: float = spread.Plan.atol
    members: tuple = field(init=False, repr=False)
    model_toml: str = field(init=False, repr=False)

    def __post_init__(self):
        if self.evaluation not in spread.MODEL_VARIANTS:
            raise InputError(f"--design {self.evaluation!r} is not one of {', '.join(spread.MODEL_VARIANTS)}")
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise InputError(f"--scenarios {self.n!r} must be a positive integer")
        object.__setattr__(self, "members", tuple(self.distribution.sample(self.n, self.seed, self.first)))
        # the workers rebuild the model from this text; read once, not for every batch
        object.__setattr__(self, "model_toml", Path(self.params.source).read_text(encoding="utf-8"))

    def plan(self, named: list[tuple[str, Profile]]) -> spread.Plan:
        """The spread plan that runs every named command on every scenario (no baselines)."""
        items = tuple(spread.Item(name, prof) for name, prof in named)
        return spread.Plan(self.params, self.distribution, items, (self.evaluation,), self.members, self.seed,
                           self.rtol, self.atol, self.compiled, self.model_toml)


@dataclass
class Evaluation:
    """One command on every scenario: clonk [rad/s] and engagement time [s] per scenario (nan: failed)."""

    theta: np.ndarray
    clonk: np.ndarray
    time_s: np.ndarray
    risk: float = math.nan
    time_quantile_s: float = math.nan
    merit: float = math.nan

    @property
    def failed(self) -> int:
        return int(np.sum(~np.isfinite(self.clonk) | ~np.isfinite(self.time_s)))


@dataclass(frozen=True)
class RobustObjective:
    """Risk of the clonk, subject to a quantile of the engagement time.

    Attributes
    ----------
    max_time_s : float
        Bound on the ``time_quantile`` quantile of the engagement time over the scenarios [s].
    time_quantile : float
        [-], 0.9 by default.
    risk : :class:`dctctrl.ocp.risk.RiskMeasure`
    """

    max_time_s: float
    time_quantile: float = 0.9
    risk: risk_mod.RiskMeasure = risk_mod.RiskMeasure()

    def __post_init__(self):
        if not (isinstance(self.max_time_s, (int, float)) and math.isfinite(self.max_time_s) and self.max_time_s > 0):
            raise InputError(f"--max-time {self.max_time_s!r} must be a positive time [s]")
        if not 0 < self.time_quantile <= 1:
            raise InputError(f"--time-quantile {self.time_quantile!r} must be in (0, 1]")

    def score(self, ev: Evaluation) -> Evaluation:
        """``ev`` with its risk, time quantile and merit filled in."""
        if ev.failed:
            ev.merit = FAILED_MERIT
            return ev
        ev.risk = self.risk(ev.clonk)
        ev.time_quantile_s = risk_mod.quantile(ev.time_s, self.time_quantile)
        ev.merit = ev.risk + TIME_PENALTY * max(0.0, ev.time_quantile_s / self.max_time_s - 1.0)
        return ev

    def feasible(self, ev: Evaluation) -> bool:
        return not ev.failed and ev.time_quantile_s <= self.max_time_s * (1 + TIME_RTOL)


class ScenarioRunner:
    """Runs commands on the scenarios, on a sweep engine (or here, in this process)."""

    def __init__(self, scenarios: Scenarios, engine=None):
        self.scenarios, self.engine = scenarios, engine
        self.runs = 0
        self.wall_s = 0.0

    def __call__(self, profiles_: list[Profile]) -> list[tuple[np.ndarray, np.ndarray]]:
        """``(clonk [rad/s], time [s])`` per scenario of each command, in scenario order."""
        t0 = time.perf_counter()
        plan = self.scenarios.plan([(f"c{i}", prof) for i, prof in enumerate(profiles_)])
        cases = plan.cases()
        if self.engine is None:
            rows = [sweep.run_case(c) for c in cases]
        else:
            futures = [self.engine.submit(c) for c in cases]
            rows = [self.engine.result(f) for f in futures]
        index = {m.index: k for k, m in enumerate(self.scenarios.members)}
        out = [(np.full(self.scenarios.n, np.nan), np.full(self.scenarios.n, np.nan)) for _ in profiles_]
        for row in rows:
            if row.get("status") != "ok":
                continue
            c, t = out[int(row["label"][1:])]
            c[index[row["member"]]] = float(row["clonk_max_rad_s"])
            t[index[row["member"]]] = float(row["engagement_time_s"])
        self.runs += len(cases)
        self.wall_s += time.perf_counter() - t0
        return out


@dataclass
class Design:
    """The outcome of :func:`design`.

    Attributes
    ----------
    family : Family
    objective : RobustObjective
    best : Evaluation
        The best feasible command met (or the least infeasible one, when none was).
    start : Evaluation
        The warm start's.
    history : list of dict
        One row per generation: evaluations so far, best merit, best risk, its time quantile.
    evaluated : list of Evaluation
        Every command the search ran, in order (the start first).
    evaluations, runs : int
    wall_s, simulation_wall_s : float
        Wall time of the design and of its batches of engagements [s].
    """

    family: Family
    objective: RobustObjective
    best: Evaluation
    start: Evaluation
    history: list
    evaluations: int
    runs: int
    wall_s: float
    simulation_wall_s: float
    evaluated: list = field(default_factory=list, repr=False)

    @property
    def profile(self) -> Profile:
        return self.family.profile(self.best.theta, source="<robust optimum>")

    @property
    def feasible(self) -> bool:
        return self.objective.feasible(self.best)


def _better(objective: RobustObjective, a: Evaluation, b: Evaluation | None) -> bool:
    """Feasible first, then the lower merit."""
    if b is None:
        return True
    fa, fb = objective.feasible(a), objective.feasible(b)
    return fa if fa != fb else a.merit < b.merit


def design(family: Family, objective: RobustObjective, evaluate, start, generations: int = 12,
           popsize: int | None = None, sigma0: float = 0.25, seed: int = 1, progress=None) -> Design:
    """Search ``family`` for the command of least merit (:class:`RobustObjective`).

    Parameters
    ----------
    family : Family
    objective : RobustObjective
    evaluate : callable(list of theta) -> list of (clonk array [rad/s], time array [s])
        The scenarios' figures of each parameter vector (:class:`ScenarioRunner` wrapped by
        :func:`family_evaluator`, or any other route to them).
    start : array_like
        The warm start ``theta`` (SI units).
    generations : int
        CMA-ES generations after the warm start.
    popsize : int, optional
        Commands per generation (CMA-ES's default ``4 + 3 ln(dim)`` when None).
    sigma0 : float
        Initial step in the unit box [-].
    seed : int
        Of the search's random stream.
    progress : callable(generation, generations, best Evaluation), optional
    """
    import cma

    t0 = time.perf_counter()
    sim0, runs0 = getattr(evaluate, "wall_s", math.nan), getattr(evaluate, "runs", 0)
    x0 = family.to_unit(family.check(start))
    opts = {"bounds": [0.0, 1.0], "seed": int(seed) + 1, "verbose": -9, "maxiter": int(generations)}
    if popsize:
        opts["popsize"] = int(popsize)
    es = cma.CMAEvolutionStrategy(np.clip(x0, 0.0, 1.0), sigma0, opts)

    def batch(thetas):
        return [objective.score(Evaluation(np.asarray(th), np.asarray(c, float), np.asarray(t, float)))
                for th, (c, t) in zip(thetas, evaluate(thetas))]

    first = batch([family.from_unit(x0)])[0]
    best, history, count, evaluated = first, [], 1, [first]
    for g in range(int(generations)):
        xs = es.ask()
        evs = batch([family.from_unit(x) for x in xs])
        evaluated += evs
        count += len(evs)
        es.tell(xs, [ev.merit for ev in evs])
        for ev in evs:
            if _better(objective, ev, best):
                best = ev
        history.append({"generation": g + 1, "evaluations": count, "best_merit": best.merit,
                        "best_risk_rad_s": best.risk, "best_time_quantile_s": best.time_quantile_s,
                        "sigma": float(es.sigma)})
        if progress:
            progress(g + 1, int(generations), best)
    sim = getattr(evaluate, "wall_s", math.nan) - sim0
    runs = getattr(evaluate, "runs", 0) - runs0
    return Design(family, objective, best, first, history, count, runs, time.perf_counter() - t0, sim, evaluated)


class FamilyEvaluator:
    """``evaluate(thetas)`` for :func:`design`: each ``theta``'s command of ``family`` on ``runner``'s scenarios."""

    def __init__(self, family: Family, runner: ScenarioRunner):
        self.family, self.runner = family, runner

    def __call__(self, thetas):
        return self.runner([self.family.profile(th) for th in thetas])

    @property
    def runs(self) -> int:
        return self.runner.runs

    @property
    def wall_s(self) -> float:
        return self.runner.wall_s


@dataclass
class FrontPoint:
    """A robust optimum at the bound of one constant pressure.

    Attributes
    ----------
    pressure_pa : float
        The constant whose engagement-time quantile over the scenarios is the bound [Pa].
    constant : Evaluation
        That constant on the scenarios (its ``time_quantile_s`` is the bound).
    design : Design
    """

    pressure_pa: float
    constant: Evaluation
    design: Design

    @property
    def max_time_s(self) -> float:
        return self.design.objective.max_time_s


def front(family_of, runner: ScenarioRunner, pressures_pa, risk: risk_mod.RiskMeasure | None = None,
          time_quantile: float = 0.9, generations: int = 12, popsize: int | None = None, seed: int = 1,
          progress=None) -> list[FrontPoint]:
    """A robust optimum at the engagement-time bound of each constant pressure in ``pressures_pa`` [Pa].

    Each bound is the ``time_quantile`` quantile of the constant's engagement time over the
    scenarios. Bounds are designed shortest first (highest pressure first), and each design
    starts from the better of the family's constant at that pressure (which meets its bound
    by construction) and the previous bound's optimum (which meets the longer bound too).
    ``family_of(bound_s)`` gives the family at a bound (the time family's starts scale with
    it). ``progress(i, n, pressure_pa, generation, generations, best)`` reports. The points
    are returned in the order of ``pressures_pa``.
    """
    from dctctrl import profiles

    risk = risk or risk_mod.RiskMeasure()
    pressures = [float(p) for p in pressures_pa]
    figures = dict(zip(pressures, runner([profiles.constant(p) for p in pressures])))
    points, previous = {}, None
    for i, p_pa in enumerate(sorted(pressures, reverse=True)):
        c, t = figures[p_pa]
        scored = RobustObjective(1.0, time_quantile, risk).score(Evaluation(np.full(0, np.nan), c, t))
        if scored.failed:
            raise InputError(f"constant {p_pa / 1e6:g} MPa failed on {scored.failed} of the design scenarios: "
                             f"it gives no engagement-time bound")
        objective = RobustObjective(scored.time_quantile_s, time_quantile, risk)
        constant = objective.score(scored)
        fam = family_of(objective.max_time_s)
        evaluate = FamilyEvaluator(fam, runner)
        start = fam.constant(p_pa)
        if previous is not None:
            candidates = [start, fam.clip(previous)]
            scored_starts = [objective.score(Evaluation(th, np.asarray(cc), np.asarray(tt)))
                             for th, (cc, tt) in zip(candidates, evaluate(candidates))]
            if _better(objective, scored_starts[1], scored_starts[0]):
                start = candidates[1]
        report = (lambda g, n, best, i=i, p_pa=p_pa: progress(i, len(pressures), p_pa, g, n, best)) if progress else None
        d = design(fam, objective, evaluate, start, generations=generations, popsize=popsize, seed=seed,
                   progress=report)
        points[p_pa] = FrontPoint(p_pa, constant, d)
        previous = d.best.theta
    return [points[p] for p in pressures]
