"""The epsilon-constraint front: the minimum clonk for every engagement-time bound, from several warm starts.

:func:`front` solves the bounds shortest first, each from the equal-time constant pressure
(:mod:`dctctrl.ocp.baselines`) and the quietest boost profiles (:func:`boost_starts`), on
the sweep's process pool when ``workers`` > 1 (:func:`_solve_start` runs in a worker), and
verifies every optimum (:mod:`dctctrl.ocp.verification`).

Units: SI (Pa, s, rad/s, N).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from dctctrl import profiles
from dctctrl.errors import InputError, SolverError
from dctctrl.ocp.baselines import constant_of_time, minimum_time
from dctctrl.ocp.objective import Objective, _feasibility
from dctctrl.ocp.problem import EngagementOCP, Solution
from dctctrl.ocp.shooting import P_SCALE, HybridShooting, _profile
from dctctrl.ocp.verification import Verification, verify
from dctctrl.params import PowertrainParams
from dctctrl.simulate import Options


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
