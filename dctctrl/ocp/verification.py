"""Verification of an optimum on the full hybrid simulator, and the dominance of one engagement over another.

:func:`verify` re-simulates an optimum's profile (default options, full clonk window) and
compares it with the OCP's prediction within :data:`TIME_TOL` and :data:`CLONK_TOL`;
:func:`dominates` compares two engagements by time and clonk.

Units: SI (s, rad/s, N, N m s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from dctctrl import measures, profiles
from dctctrl.ocp.problem import Solution
from dctctrl.ocp.shooting import force_peaks
from dctctrl.params import PowertrainParams
from dctctrl.simulate import Options, Result, Simulator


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
