"""A line-pressure search on the backlash model, where the clonk is an ensemble mean.

With backlash the rattle after lock-up is chaotic: one run's clonk is a sample,
and the measure is the mean over an ensemble of neighbouring pressures
(:func:`dctctrl.studies.ensemble`). There is no Gramian and no gradient: the
optimiser of :mod:`dctctrl.ocp` works on the no-backlash model only. This module
searches a small family of profiles directly on the ensemble mean instead.

Why a release family. With the near-elastic contacts of the calibrated model the
ensemble clonk falls with the engagement time, whatever the profile's shape
(``docs/optimize.md``, "On the backlash model"), and constant pressure lies on or
above that trend. So the candidates are shapes that are not constant and that use
the whole time budget. :func:`release_profile` holds ``p_high`` until ``t_high``,
then ramps at a fraction of the rate limit down to ``p_end``, which is held.
:func:`fit_release` chooses ``t_high`` so that each shape engages just within the
bound.

Selection without bias. The search screens every candidate on members
``SCREEN_FIRST ..`` of the ensemble, confirms the best :data:`CONFIRM_TOP` on
the disjoint members ``CONFIRM_FIRST ..``, and reports the confirmed best on
members ``0 .. n-1``: the ensemble ``dctctrl compare`` and ``simulate --neighbours``
use, which the selection never saw.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from scipy.stats import qmc

from dctctrl import profiles, studies
from dctctrl.errors import InputError, SolverError
from dctctrl.profiles import Profile
from dctctrl.simulate import Options, Simulator

#: Bounds of the release family: ``p_high`` [Pa] (as a fraction of ``actuator.p_max``), ``t_high`` [s]
#: (as a fraction of the engagement-time bound; fitted, :func:`fit_release`), ``p_end`` [Pa], ramp
#: slope [fraction of ``actuator.p_rate_max``].
P_HIGH_FRACTION = (0.4, 1.0)
T_HIGH_FRACTION = (0.02, 0.6)
P_END_PA = (0.5e6, 6e6)
SLOPE_FRACTION = (0.2, 1.0)
#: The nominal engagement time a candidate is fitted to, as a fraction of the bound (room for the
#: members' spread), and the halvings of the fit.
TARGET_FRACTION = 0.97
FIT_STEPS = 7
#: First ensemble member of the screening and of the confirmation (disjoint from ``0 .. n-1``).
SCREEN_FIRST, CONFIRM_FIRST = 100, 200
#: Candidates confirmed after the screening.
CONFIRM_TOP = 3


def release_profile(p_high: float, t_high: float, p_end: float, slope: float, source: str = "<search>") -> Profile:
    """``p_high`` [Pa] until ``t_high`` [s], then down at ``slope`` [Pa/s] to ``p_end`` [Pa], held.

    A ``piecewise_linear`` profile of three knots (``p_end >= p_high`` holds ``p_high``).
    """
    if not slope > 0:
        raise InputError(f"{source}: the release slope must be positive, got {slope!r} Pa/s")
    p_end = min(p_end, p_high)
    t_end = t_high + max((p_high - p_end) / slope, 1e-6)
    return profiles.PiecewiseLinear(times=(0.0, t_high, t_end), pressures=(p_high, p_high, p_end), source=source)


@dataclass
class Evaluation:
    """One profile's ensemble: clonk mean and SEM [rad/s], the slowest and fastest member's engagement [s]."""

    name: str
    profile: Profile
    first: int
    clonk_max_rad_s: float
    clonk_sem_rad_s: float
    engagement_time_s: float
    fastest_engagement_s: float
    members_rad_s: list = field(default_factory=list)

    def row(self) -> dict:
        return {"name": self.name, "first_member": self.first, "members": len(self.members_rad_s),
                "engagement_time_s": self.engagement_time_s, "clonk_max_rad_s": self.clonk_max_rad_s,
                "clonk_sem_rad_s": self.clonk_sem_rad_s}


def evaluate(p, profile: Profile, variant: str, options: Options, n: int, first: int = 0, name: str = "",
             workers: int = 2) -> Evaluation:
    """The ensemble of members ``first .. first+n-1`` of ``profile`` (:func:`dctctrl.studies.ensemble`)."""
    cases = studies.ensemble(p, profile, variant, options, n, label=name, workers=workers, first=first,
                             log_members=False)
    clonks = [c.result.clonk().max_rad_s for c in cases]
    s = studies.spread(clonks)
    times = [c.result.engagement_time_s for c in cases]
    return Evaluation(name, profile, first, s["mean"], s["sem"], max(times), min(times), clonks)


@dataclass
class Search:
    """A search's record: every screened and confirmed evaluation and the reported one."""

    max_time_s: float
    screened: list
    confirmed: list
    best: Evaluation | None

    def rows(self) -> list[dict]:
        """Every evaluation, with its stage (``screen``, ``confirm``, ``report``) and the profile's knots."""
        out = []
        for stage, evs in (("screen", self.screened), ("confirm", self.confirmed),
                           ("report", [self.best] if self.best else [])):
            for e in evs:
                out.append({"stage": stage, **e.row(), "feasible": e.engagement_time_s <= self.max_time_s,
                            "times_s": list(getattr(e.profile, "times", ())),
                            "pressures_pa": list(getattr(e.profile, "pressures", ()))})
        return out


def fit_release(sim: Simulator, p_high: float, p_end: float, slope: float, max_time_s: float,
                source: str = "<search>") -> Profile:
    """The release profile of this shape that engages just within the bound, by bisection on ``t_high``.

    A longer hold engages sooner. :data:`FIT_STEPS` halvings of ``t_high`` within
    :data:`T_HIGH_FRACTION` of ``max_time_s`` [s] keep the shortest hold seen whose nominal run
    engages by ``TARGET_FRACTION * max_time_s`` (the longest hold if none does): the ensemble
    clonk falls with engagement time, so the quietest candidates of a shape engage near the bound.
    """
    target = TARGET_FRACTION * max_time_s
    lo, hi = (f * max_time_s for f in T_HIGH_FRACTION)
    for _ in range(FIT_STEPS):
        mid = 0.5 * (lo + hi)
        try:
            t = sim.run(+1, profile=release_profile(p_high, mid, p_end, slope, source)).engagement_time_s
        except SolverError:  # does not engage within Options.t_max: too short a hold
            t = float("inf")
        lo, hi = (mid, hi) if t > target else (lo, mid)
    return release_profile(p_high, hi, p_end, slope, source)


def candidates(p, max_time_s: float, n: int, variant: str = "backlash", options: Options | None = None,
               seed: int = 0) -> list[tuple[str, Profile]]:
    """``n`` release shapes on a scrambled Latin hypercube, each fitted to the bound (:func:`fit_release`)."""
    a = p.actuator
    lo = [P_HIGH_FRACTION[0] * a.p_max, P_END_PA[0], SLOPE_FRACTION[0] * a.p_rate_max]
    hi = [P_HIGH_FRACTION[1] * a.p_max, P_END_PA[1], SLOPE_FRACTION[1] * a.p_rate_max]
    x = qmc.scale(qmc.LatinHypercube(d=3, seed=seed).random(n), lo, hi)
    to_lockup = replace(options or Options(), post_lockup=1e-6)  # the time only: no clonk window
    sim = Simulator(p, release_profile(hi[0], 0.5 * max_time_s, lo[1], hi[2]), variant, to_lockup)
    return [(f"release_{i:02d}", fit_release(sim, *xi, max_time_s, source=f"<search release_{i:02d}>"))
            for i, xi in enumerate(x)]


def search(p, max_time_s: float, variant: str = "backlash", options: Options | None = None, n_candidates: int = 32,
           n_screen: int = 8, n_confirm: int = 16, n_report: int = 16, extra=(), seed: int = 0,
           workers: int = 2, progress=None) -> Search:
    """The quietest ensemble mean among release profiles (and ``extra``) engaging within ``max_time_s`` [s].

    Parameters
    ----------
    p : PowertrainParams
    max_time_s : float
        Engagement-time bound [s]; a candidate is feasible when its slowest member engages by then.
    variant : str
        Model variant (``"backlash"``; the search is meant for the chaotic rattle).
    options : Options
        Solver settings of every run.
    n_candidates, n_screen, n_confirm, n_report : int
        Release profiles screened; members of the screening, of the confirmation and of the
        reported ensemble.
    extra : sequence of (name, Profile)
        Further candidates (e.g. the no-backlash optimum of the bound).
    progress : callable, optional
        Called with a one-line message after every evaluation.

    Returns
    -------
    Search
        ``best`` is None when no candidate engages within the bound.
    """
    options = options or Options()
    say = progress or (lambda msg: None)
    screened = []
    for name, prof in [*candidates(p, max_time_s, n_candidates, variant, options, seed), *extra]:
        try:
            ev = evaluate(p, prof, variant, options, n_screen, SCREEN_FIRST, name, workers)
        except (SolverError, InputError) as e:
            say(f"{name}: skipped ({e})")
            continue
        screened.append(ev)
        say(f"screen {len(screened)}: {name} {1e3 * ev.engagement_time_s:.2f} ms, clonk {ev.clonk_max_rad_s:.3f} "
            f"+- {ev.clonk_sem_rad_s:.3f} rad/s")
    feasible = sorted((e for e in screened if e.engagement_time_s <= max_time_s), key=lambda e: e.clonk_max_rad_s)
    confirmed = []
    for e in feasible[:CONFIRM_TOP]:
        confirmed.append(evaluate(p, e.profile, variant, options, n_confirm, CONFIRM_FIRST, e.name, workers))
        c = confirmed[-1]
        say(f"confirm: {c.name} clonk {c.clonk_max_rad_s:.3f} +- {c.clonk_sem_rad_s:.3f} rad/s")
    ok = [c for c in confirmed if c.engagement_time_s <= max_time_s]
    best = None
    if ok:
        chosen = min(ok, key=lambda c: c.clonk_max_rad_s)
        best = evaluate(p, chosen.profile, variant, options, n_report, 0, chosen.name, workers)
        say(f"report: {best.name} {1e3 * best.engagement_time_s:.2f} ms, clonk {best.clonk_max_rad_s:.3f} "
            f"+- {best.clonk_sem_rad_s:.3f} rad/s (members 0..{n_report - 1})")
    return Search(max_time_s, screened, confirmed, best)


def margin_se(a: Evaluation, b: Evaluation) -> float:
    """How many combined standard errors ``a`` is quieter than ``b`` (:func:`dctctrl.studies.margin_se`)."""
    return studies.margin_se(a.clonk_max_rad_s, a.clonk_sem_rad_s, b.clonk_max_rad_s, b.clonk_sem_rad_s)


__all__ = ["CONFIRM_TOP", "Evaluation", "Search", "candidates", "evaluate", "fit_release", "margin_se",
           "release_profile", "search"]
