"""The constant-pressure baselines: their engagements, the fastest one, and the constant of an engagement time.

:func:`constant_run` simulates a constant line pressure, :func:`minimum_time` is the
fastest engagement the actuator allows, and :func:`constant_of_time` finds the constant
pressure of an engagement time by :func:`bisect_pressure`. The front is laid out against
:data:`BASELINE_PRESSURES` and starts every bound from its equal-time constant.

Units: SI (Pa, s).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

from dctctrl import profiles
from dctctrl.errors import InputError, SolverError
from dctctrl.params import PowertrainParams
from dctctrl.simulate import Options, Result, Simulator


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
