"""Open-loop, shaped and optimal line-pressure profiles compared on one model (``dctctrl compare``).

Every profile of a :class:`Plan` is evaluated three ways (:data:`VARIANTS`):

* ``no-backlash``: one run. After lock-up the no-backlash model is linear, so
  its clonk is deterministic;
* ``backlash``: the ensemble of ``neighbours`` runs with the line pressure
  scaled by ``1 + k * studies.ENSEMBLE_STEP`` (downwards at the pressure limit; ``k = 0 .. n-1``, as
  ``dctctrl simulate --neighbours``): the post-lockup rattle is chaotic, so one
  run's clonk is one sample, and the row gives the ensemble mean and its
  standard error (:func:`dctctrl.studies.spread`);
* ``backlash-damped``: the same ensemble on the backlash model with the contact
  dampings of the damped-contact model ``models/reference_damped_contacts.toml``
  (a literature damping ratio on each contact's own mass-spring,
  :mod:`dctctrl.contacts`; :data:`dctctrl.studies.DAMPED_CONTACTS` holds its four
  values), which shows whether a conclusion depends on the near-elastic contacts
  of the calibrated model.

The runs are independent: :func:`run` spreads them over local worker processes
with the sweep's machinery (:class:`dctctrl.sweep.LocalEngine`,
:func:`dctctrl.sweep.simulator_for`, :func:`dctctrl.sweep.result_columns`), so
a worker builds one :class:`~dctctrl.simulate.Simulator` per model variant and
profile shape and runs every profile and ensemble member of that shape on it.
A failing run becomes a failed row with its reason; the other rows are kept.

:func:`write_report` writes the results folder: ``compare.csv``, ``plane.png``
(engagement time against clonk), ``pressures.png``, ``speeds.png`` (constant
5 MPa against the optimal profile of closest engagement time), each evaluated
profile as a TOML file in ``profiles/`` and ``report.md``; :func:`summary` is
the JSON contract of ``dctctrl compare --json``.
"""

from __future__ import annotations

import hashlib
import re
import time
import tomllib
from dataclasses import dataclass, field
from dataclasses import replace as dc_replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl import params as params_mod
from dctctrl import contacts, profiles, report, spread, studies, sweep
from dctctrl.errors import InputError, SolverError
from dctctrl.profiles import Profile
from dctctrl.simulate import Options, Result

#: The three evaluations of every profile, in report order, and the model variant and parameter overrides
#: (``section.field``, value) of each (:data:`dctctrl.spread.MODEL_VARIANTS`).
VARIANTS = spread.EVALUATIONS
MODEL_VARIANTS = spread.MODEL_VARIANTS
#: Constant line pressures of the default set [Pa] (BRIEF section 5's baselines).
DEFAULT_PRESSURES_PA = (1e6, 2e6, 3e6, 4e6, 5e6, 10e6)
#: Profiles shipped in ``controllers/`` that the default set evaluates.
DEFAULT_SHIPPED = ("step", "ramp", "two_level", "table", "event_scheduled")
#: Ensemble size of the backlash evaluations.
DEFAULT_NEIGHBOURS = 16
#: The ``--quick`` set: a smoke run for tests and a first look (well under a minute on 2 cores).
QUICK_PRESSURES_PA = (2e6, 5e6)
QUICK_SHIPPED = ("two_level",)
QUICK_NEIGHBOURS = 4
QUICK_VARIANTS = ("no-backlash", "backlash")
#: The constant pressure whose speeds ``speeds.png`` draws against the optimum of closest engagement time [Pa].
SPEEDS_REFERENCE_PA = 5e6
#: Kind of a row by :attr:`Profile.kind` (the optimal profiles are kind ``optimal`` whatever their file's kind).
KIND_NAMES = {"constant": "constant", "step": "step", "ramp": "ramp", "two_level": "two-level", "table": "table",
              "piecewise_constant": "piecewise-constant", "piecewise_linear": "piecewise-linear",
              "event_scheduled": "event-scheduled"}
#: Signals kept from the nominal no-backlash run of each profile, for the pressure and speed figures.
TRACE_SIGNALS = ("p_L", "p_A", "p_B", "omega_S2", "omega_P2", "omega_R2")
#: A profile's name becomes a file name in the results folder.
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
PROFILES_DIR = "profiles"


@dataclass(frozen=True)
class OptimalProfile:
    """An optimal line-pressure profile to compare, as the optimiser saved it.

    Attributes
    ----------
    name : str
        Row name (letters, digits, ``_ . -``; also its file name in the results folder).
    profile_path : Path
        Its profile TOML (written by ``dctctrl optimize``; loadable by :func:`dctctrl.profiles.load_profile`).
    verified : bool
        Whether the optimiser's re-simulation agreed with its prediction (BRIEF section 5); for a
        robust design, whether it dominated its constant over the verification sample.
    kind : str
        ``"optimal"`` (the nominal front) or ``"robust"`` (the robust front, :mod:`dctctrl.robust_front`).
    """

    name: str
    profile_path: Path
    verified: bool
    kind: str = "optimal"


@dataclass(frozen=True)
class Entry:
    """One profile of a comparison.

    Attributes
    ----------
    name : str
        Row name, unique in the plan.
    kind : str
        ``constant``, ``step``, ``ramp``, ``two-level``, ``table``, ``optimal`` or ``robust``.
    profile : Profile
        The nominal line-pressure profile [Pa over s].
    source : str
        The file it came from, or ``"<memory>"`` for a constant pressure.
    verified : bool or None
        For an optimal profile, whether the optimiser verified it; else None.
    """

    name: str
    kind: str
    profile: Profile
    source: str
    verified: bool | None = None

    @property
    def pressure_pa(self) -> float | None:
        """The line pressure of a constant profile [Pa]; None for any other."""
        return float(self.profile.p) if self.profile.kind == "constant" else None


@dataclass(frozen=True)
class Job:
    """One engagement of a comparison: member ``member`` of the ``variant`` evaluation of profile ``entry``."""

    entry: str
    variant: str
    member: int
    case: sweep.Case
    traces: bool = False
    sample: bool = False  # a member of the spread sample, not of the neighbour ensemble


@dataclass(frozen=True)
class Plan:
    """What a comparison evaluates: profiles x :data:`VARIANTS`, with ``neighbours`` runs per backlash ensemble."""

    params: params_mod.PowertrainParams
    entries: tuple
    neighbours: int
    options: Options
    variants: tuple = VARIANTS
    model_toml: str = field(default="", repr=False)
    #: the spread sample every profile and variant also runs on (:mod:`dctctrl.spread`), and its distribution
    sample: tuple = ()
    distribution: spread.Distribution | None = None
    seed: int = spread.DEFAULT_SEED
    #: the saved robust front whose designs are rows of kind ``robust`` (its ``front.json``), shown first
    robust_front: dict | None = field(default=None, repr=False)

    def members(self, variant: str) -> int:
        """Runs of one evaluation: 1 without backlash (deterministic), else the ensemble size."""
        return 1 if variant == "no-backlash" else self.neighbours

    def jobs(self) -> list[Job]:
        """Every engagement, longest first (backlash), one model variant and profile shape together.

        Consecutive jobs share a :attr:`dctctrl.sweep.Case.build_key`, so the simulator a
        worker keeps (:func:`dctctrl.sweep.simulator_for`) serves the next job too.
        """
        sha = hashlib.sha256(self.model_toml.encode()).hexdigest()[:16]
        out = []
        for variant in self.variants:
            model_variant, overrides = MODEL_VARIANTS[variant]
            for e in self.entries:
                n = self.members(variant)
                for k in range(n):
                    prof = e.profile if k == 0 else e.profile.scaled(
                        studies.neighbour_factor(e.profile, k, n, self.params.actuator.p_max))
                    case = sweep.Case(self.params.name, self.params.source, sha, model_variant, prof.max_pressure(),
                                      "+", overrides, self.options.rtol, self.options.atol, self.model_toml,
                                      self.options.compiled, prof, e.name, engaged=self.options.engaged)
                    out.append(Job(e.name, variant, k, case, traces=(variant == "no-backlash" and k == 0)))
            base = params_mod.replace(self.params, dict(overrides)) if overrides else self.params
            for m in self.sample:
                over = tuple(sorted({**dict(overrides), **self.distribution.overrides(base, m)}.items()))
                for e in self.entries:
                    case = spread.SpreadCase(self.params.name, self.params.source, sha, model_variant,
                                             e.profile.max_pressure(), "+" if m.chamfer > 0 else "-", over,
                                             self.options.rtol, self.options.atol, self.model_toml,
                                             self.options.compiled, e.profile, e.name, self.options.engaged,
                                             label=e.name, evaluation=variant, member=m.index)
                    out.append(Job(e.name, variant, m.index, case, sample=True))
        rank = {v: i for i, v in enumerate(("backlash", "backlash-damped", "no-backlash"))}
        return sorted(out, key=lambda j: (rank[j.variant], j.case.run_profile.n_segments, j.sample, j.entry,
                                          j.member))


def constant_name(p_pa: float) -> str:
    """Row name of a constant line pressure, e.g. ``constant_2MPa``."""
    return f"constant_{p_pa / 1e6:g}MPa"


def _entry(name: str, kind: str, prof: Profile, p: params_mod.PowertrainParams, verified=None) -> Entry:
    if not NAME_RE.match(name):
        raise InputError(f"{prof.source}: profile name {name!r} must be letters, digits, '_', '.' or '-' "
                         "(it names a file in the results folder)")
    profiles.check_limit(prof, p.actuator.p_max, f"{prof.source} (actuator.p_max of {p.source})")
    if prof.max_pressure() <= 0:
        raise InputError(f"{prof.source}: the profile never rises above 0 Pa; an engagement needs a pressure")
    return Entry(name, kind, prof, prof.source, verified)


def make_plan(p: params_mod.PowertrainParams, optimal=(), quick: bool = False, neighbours: int | None = None,
              options: Options | None = None, extra=(), spread_n: int = 0, seed: int = spread.DEFAULT_SEED,
              distribution: spread.Distribution | None = None) -> Plan:
    """The default (or ``quick``) set of profiles, plus ``optimal``, checked before anything runs.

    Parameters
    ----------
    p : PowertrainParams
        As loaded by :func:`dctctrl.params.load` (its ``source`` file is what the workers read).
    optimal : iterable of OptimalProfile
        Optimal profiles to add (kind ``optimal``).
    quick : bool
        :data:`QUICK_PRESSURES_PA`, :data:`QUICK_SHIPPED`, :data:`QUICK_NEIGHBOURS` and
        :data:`QUICK_VARIANTS` (no damped contacts) instead of the defaults.
    neighbours : int, optional
        Ensemble size of the backlash evaluations (>= 2; default :data:`DEFAULT_NEIGHBOURS`,
        or :data:`QUICK_NEIGHBOURS` with ``quick``).
    options : Options, optional
        Solver settings of every run (default: the simulator defaults).
    extra : iterable of str
        Profiles to add to the default set: names in ``controllers/`` or TOML files, each
        a row named after its file stem.
    spread_n, seed, distribution :
        Also run every profile and variant on members ``0 .. spread_n - 1`` of ``seed`` drawn
        from ``distribution`` (default ``models/spread.toml``); 0: no spread figures.

    Raises
    ------
    InputError
        One line: a malformed or over-limit profile file (naming the file and the field),
        a bad or repeated profile name, fewer than 2 neighbours.
    """
    neighbours = (QUICK_NEIGHBOURS if quick else DEFAULT_NEIGHBOURS) if neighbours is None else int(neighbours)
    if neighbours < 2:
        raise InputError(f"--neighbours {neighbours}: a standard error needs at least 2 runs")
    text = Path(p.source).read_text(encoding="utf-8")
    # the workers rebuild the parameters from this text: it must be the set the caller holds
    if params_mod.from_dict(tomllib.loads(text), name=p.name, source=p.source) != p:
        raise ValueError(f"{p.source}: the parameters differ from their file; compare runs a parameter file")
    entries = [_entry(constant_name(pr), "constant",
                      profiles.constant(pr, source=f"dctctrl compare's constant {pr / 1e6:g} MPa"), p)
               for pr in (QUICK_PRESSURES_PA if quick else DEFAULT_PRESSURES_PA)]
    for name in (*(QUICK_SHIPPED if quick else DEFAULT_SHIPPED), *extra):
        prof = profiles.load_profile(profiles.resolve_profile(name))
        entries.append(_entry(Path(name).stem, KIND_NAMES.get(prof.kind, prof.kind), prof, p))
    for o in optimal:
        prof = profiles.load_profile(Path(o.profile_path))
        entries.append(_entry(o.name, o.kind, prof, p, bool(o.verified)))
    seen = set()
    for e in entries:
        if e.name in seen:
            raise InputError(f"{e.source}: profile name {e.name!r} is used twice; give each profile its own name")
        seen.add(e.name)
    sample = ()
    if spread_n:
        if spread_n < 2:
            raise InputError(f"--spread {spread_n}: a spread needs at least 2 members")
        distribution = distribution or spread.load(spread.DEFAULT_SPREAD, p)
        sample = tuple(distribution.sample(spread_n, seed))
        for v in (QUICK_VARIANTS if quick else VARIANTS):  # refuse a bad member before anything runs
            fixed = dict(MODEL_VARIANTS[v][1])
            for m in sample:
                distribution.member_params(params_mod.replace(p, fixed) if fixed else p, m)
    return Plan(p, tuple(entries), neighbours, options or Options(), QUICK_VARIANTS if quick else VARIANTS,
                model_toml=text, sample=sample, distribution=distribution, seed=seed)


# ----------------------------------------------------------------------------- running


def _trim(res: Result) -> Result:
    """``res`` with only :data:`TRACE_SIGNALS`: what the figures draw, a fraction of the pickle."""
    return dc_replace(res, signals={n: res.signals[n] for n in TRACE_SIGNALS},
                      units={n: res.units[n] for n in TRACE_SIGNALS})


def run_job(job: Job) -> dict:
    """Run one engagement on a worker; never raises.

    Returns
    -------
    dict
        ``entry``, ``variant``, ``member``, ``status`` ("ok" or the one-line error),
        ``wall_s`` and ``cpu_s`` [s] (:func:`dctctrl.sweep.cpu_time`: the compiler of a first
        build included), the measures of :func:`dctctrl.sweep.result_columns` when ok, and
        for a job with ``traces`` the run with :data:`TRACE_SIGNALS` as ``result``.
    """
    t0, c0 = time.perf_counter(), sweep.cpu_time()
    out = {"entry": job.entry, "variant": job.variant, "member": job.member, "sample": job.sample}
    try:
        res = sweep.simulator_for(job.case).run(+1, profile=job.case.run_profile, params=sweep.params_for(job.case))
        out.update(sweep.result_columns(res), status="ok")
        if job.traces:
            out["result"] = _trim(res)
    except Exception as exc:  # noqa: BLE001 - a failing run is a failed row, the comparison goes on
        out["status"] = sweep.failure_message(exc)
    out.update(wall_s=time.perf_counter() - t0, cpu_s=sweep.cpu_time() - c0)
    return out


@dataclass
class Comparison:
    """The evaluated plan: one row per profile and variant, and the traces of the no-backlash runs.

    Attributes
    ----------
    plan : Plan
    rows : list of dict
        In plan order (profiles, then variants); keys as in :func:`summary` but ``profile``.
    results : dict
        Profile name -> its no-backlash :class:`~dctctrl.simulate.Result` with :data:`TRACE_SIGNALS` only.
    wall_s : float
        Wall time of the runs [s].
    workers : int
        Worker processes used.
    cpu_s : float
        CPU time of the runs summed over the workers, simulator builds and their C compiler
        included [s]; on an otherwise idle machine ``wall_s`` is about ``cpu_s / workers``.
    """

    plan: Plan
    rows: list
    results: dict
    wall_s: float
    workers: int
    cpu_s: float = 0.0


def spread_figures(rows: list[dict], runs: list[dict], members: int) -> None:
    """Add each row's figures over the spread sample (``row["spread"]``) from the sample's runs.

    The baseline of a row that is not a constant is the constant of the same variant with
    the shortest no-backlash nominal engagement time at or above the row's own (the
    nearest constant that engages no faster); the share counts the members in which the
    row's clonk is below that constant's.
    """
    ok = {}  # (entry, variant) -> {member: its run}, the runs that succeeded
    for r in runs:
        if r["status"] == "ok":
            ok.setdefault((r["entry"], r["variant"]), {})[r["member"]] = r

    def clonks(name, variant):
        return {k: r["clonk_max_rad_s"] for k, r in ok.get((name, variant), {}).items()}

    nominal = {r["name"]: r["engagement_time_s"] for r in _ok(rows, "no-backlash")}
    for row in rows:
        mine = ok.get((row["name"], row["variant"]), {})
        fig = {"members": members, "ok": len(mine),
               "clonk_max_rad_s": spread.describe(r["clonk_max_rad_s"] for r in mine.values()),
               "engagement_time_s": spread.describe(r["engagement_time_s"] for r in mine.values()),
               "baseline": None, **spread.paired({}, {})}
        t = nominal.get(row["name"])
        if row["kind"] != "constant" and t is not None:
            slower = sorted((nominal[c["name"]], c["name"]) for c in rows if c["kind"] == "constant"
                            and c["variant"] == row["variant"] and nominal.get(c["name"], -1.0) >= t)
            if slower:
                fig["baseline"] = slower[0][1]
                fig.update(spread.paired(clonks(row["name"], row["variant"]), clonks(slower[0][1], row["variant"])))
        row["spread"] = fig


def _mean(values) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def aggregate(entry: Entry, variant: str, runs: list[dict]) -> dict:
    """One row from the runs of an evaluation: their means, and for an ensemble the clonk's spread.

    An ensemble's clonk is :func:`dctctrl.studies.spread` of its members'
    ``clonk_max_rad_s``: mean, sample standard deviation and standard error of the
    mean. A row with a failed run has that run's reason in ``status`` and the
    numbers of the runs that succeeded (null if none).
    """
    runs = sorted(runs, key=lambda r: r["member"])
    ok = [r for r in runs if r["status"] == "ok"]
    failed = [r for r in runs if r["status"] != "ok"]
    ensemble = variant != "no-backlash"
    row = {"name": entry.name, "kind": entry.kind, "variant": variant, "pressure_pa": entry.pressure_pa,
           "verified": entry.verified, "engagement_time_s": None, "clonk_max_rad_s": None, "clonk_sem_rad_s": None,
           "clonk_std_rad_s": None, "clonk_members_rad_s": None, "second_bump_ratio": None,
           "lockup_impulse_nms": None, "runs": len(ok), "source": entry.source}
    if ok:
        clonks = [r["clonk_max_rad_s"] for r in ok]
        row.update(engagement_time_s=_mean(r["engagement_time_s"] for r in ok),
                   second_bump_ratio=_mean(r["second_bump_ratio"] for r in ok),
                   lockup_impulse_nms=_mean(r["lockup_impulse_nms"] for r in ok))
        if ensemble:
            st = studies.spread(clonks)
            row.update(clonk_max_rad_s=st["mean"], clonk_members_rad_s=clonks)
            if st["n"] > 1:
                row.update(clonk_sem_rad_s=st["sem"], clonk_std_rad_s=st["std"])
        else:
            row["clonk_max_rad_s"] = float(clonks[0])
    if not failed:
        row["status"] = "ok"
    elif len(runs) == 1:
        row["status"] = failed[0]["status"]
    else:
        row["status"] = f"{len(failed)} of {len(runs)} runs failed: {failed[0]['status']}"
    return row


def run(plan: Plan, workers: int = 2, progress: bool | None = None) -> Comparison:
    """Evaluate every job of ``plan`` on ``workers`` local processes, with a progress bar on stderr.

    Parameters
    ----------
    plan : Plan
    workers : int
        Local worker processes (>= 1).
    progress : bool, optional
        Report on stderr (default True; :class:`dctctrl.progress.Progress`): a bar on a
        terminal from the start, one line per finished row on a pipe. False: silent.

    Raises
    ------
    KeyboardInterrupt
        Ctrl-C: the workers are stopped, nothing is kept.
    SolverError
        A worker process died (killed or crashed).
    """
    from dctctrl.progress import Progress

    if workers < 1:
        raise InputError(f"--workers must be a positive integer, got {workers}")
    jobs = plan.jobs()
    workers = min(workers, len(jobs))
    t0 = time.perf_counter()
    done: list[dict] = []
    left = {}  # runs still to finish per row
    for j in jobs:
        left[(j.entry, j.variant)] = left.get((j.entry, j.variant), 0) + 1
    bar = Progress(len(jobs), "compare", "run", enabled=progress is not False)
    bar.status(f"{len(left)} rows on {workers} workers: building simulators"
               + (" (C, compiled once per machine)" if plan.options.compiled else ""))
    try:
        engine = sweep.LocalEngine(workers)
    except BaseException:
        bar.close()
        raise
    try:
        futures = [engine.submit(j, run_job) for j in jobs]
        for fut in engine.as_completed(futures):
            try:
                r = engine.result(fut)
            except sweep.WorkerDied as exc:
                raise SolverError(f"compare stopped: {exc}; no results were kept") from None
            done.append(r)
            key = (r["entry"], r["variant"])
            left[key] -= 1
            if r["status"] != "ok":
                bar.status(f"{sum(d['status'] != 'ok' for d in done)} failed (last: {r['variant']} {r['entry']})")
            bar.step(f"{r['variant']} {r['entry']} done" if not left[key] else "")
    except BaseException:
        bar.close()
        engine.abort()
        raise
    bar.close()
    engine.close()
    wall = time.perf_counter() - t0
    by_key: dict = {}
    for r in done:
        if not r.get("sample"):
            by_key.setdefault((r["entry"], r["variant"]), []).append(r)
    rows = [aggregate(e, v, by_key[(e.name, v)]) for e in plan.entries for v in plan.variants]
    if plan.sample:
        spread_figures(rows, [r for r in done if r.get("sample")], len(plan.sample))
    results = {r["entry"]: r["result"] for r in done if "result" in r}
    return Comparison(plan, rows, results, wall, workers, float(sum(r["cpu_s"] for r in done)))


# ----------------------------------------------------------------------------- report

#: Marker and colour of each row kind in ``plane.png``.
KIND_STYLE = {"constant": ("o", "C0"), "step": ("s", "C1"), "ramp": ("^", "C2"), "two-level": ("D", "C3"),
              "table": ("v", "C4"), "optimal": ("*", "C5"), "piecewise-constant": ("P", "C6"),
              "piecewise-linear": ("X", "C7"), "event-scheduled": ("h", "C8"), "robust": ("p", "C9")}

#: ``compare.csv`` columns (SI units in the headers) and the row key of each.
CSV_COLUMNS = [("name", "name"), ("kind", "kind"), ("variant", "variant"), ("pressure [Pa]", "pressure_pa"),
               ("verified", "verified"), ("runs", "runs"), ("engagement_time [s]", "engagement_time_s"),
               ("clonk_max [rad/s]", "clonk_max_rad_s"), ("clonk_sem [rad/s]", "clonk_sem_rad_s"),
               ("clonk_std [rad/s]", "clonk_std_rad_s"), ("second_bump_ratio [-]", "second_bump_ratio"),
               ("lockup_impulse [N m s]", "lockup_impulse_nms"), ("profile", "profile"), ("status", "status")]
#: The columns a comparison with a spread sample adds: ``(header, figure, statistic)`` of ``row["spread"]``.
SPREAD_COLUMNS = [("spread_runs", "ok", None), ("spread_clonk_mean [rad/s]", "clonk_max_rad_s", "mean"),
                  ("spread_clonk_median [rad/s]", "clonk_max_rad_s", "median"),
                  ("spread_clonk_p90 [rad/s]", "clonk_max_rad_s", "p90"),
                  ("spread_engagement_time_mean [s]", "engagement_time_s", "mean"),
                  ("spread_engagement_time_p90 [s]", "engagement_time_s", "p90"),
                  ("spread_baseline", "baseline", None), ("spread_quieter_share [-]", "beats_baseline_share", None)]


def _spread_value(row: dict, figure: str, stat: str | None):
    fig = row.get("spread") or {}
    v = fig.get(figure)
    return v.get(stat) if stat and isinstance(v, dict) else v


def spread_rows(rows: list[dict]) -> list[list[str]]:
    """Markdown rows of the spread figures: clonk mean, median, p90 [rad/s], time mean, p90 [ms], share."""
    out = []
    for r in rows:
        f = r.get("spread")
        if not f:
            continue
        c, t = f["clonk_max_rad_s"], f["engagement_time_s"]
        share = "-" if f["beats_baseline_share"] is None else f"{100 * f['beats_baseline_share']:.0f}% of {f['paired']}"
        out.append([r["name"], r["variant"], f"{f['ok']}/{f['members']}", _fmt(c["mean"], ".4g"),
                    _fmt(c["median"], ".4g"), _fmt(c["p90"], ".4g"),
                    "-" if t["mean"] is None else f"{1e3 * t['mean']:.2f}",
                    "-" if t["p90"] is None else f"{1e3 * t['p90']:.2f}", f["baseline"] or "-", share])
    return out


SPREAD_HEADER = ["profile", "variant", "runs", "clonk mean [rad/s]", "median", "p90", "time mean [ms]", "p90 [ms]",
                 "baseline (nearest slower constant)", "quieter than baseline"]


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _ok(rows, variant=None):
    return [r for r in rows if r["status"] == "ok" and r["clonk_max_rad_s"] is not None
            and (variant is None or r["variant"] == variant)]


def plot_plane(cmp: Comparison, path: Path | None = None):
    """Engagement time [ms] against clonk max [rad/s]: one panel per variant, one marker per kind.

    Ensembles carry error bars of one standard error of the mean; the optimal
    profiles are joined by a line (the front), and so are the constant pressures.
    Written to ``path``, or returned as a figure when ``path`` is None
    (:func:`dctctrl.report.finish`).
    """
    variants = list(cmp.plan.variants)
    fig, axes = plt.subplots(1, len(variants), figsize=(5.2 * len(variants), 4.6), sharex=True, sharey=True,
                             squeeze=False)
    for ax, variant in zip(axes[0], variants):
        rows = _ok(cmp.rows, variant)
        for kind, (marker, color) in KIND_STYLE.items():
            sel = sorted((r for r in rows if r["kind"] == kind), key=lambda r: r["engagement_time_s"])
            if not sel:
                continue
            x = [1e3 * r["engagement_time_s"] for r in sel]
            y = [r["clonk_max_rad_s"] for r in sel]
            sem = [r["clonk_sem_rad_s"] or 0.0 for r in sel]
            line = "-" if kind in ("optimal", "constant", "robust") else "none"
            ax.errorbar(x, y, yerr=sem, marker=marker, color=color, ls=line, lw=0.9,
                        ms=7 if kind in ("optimal", "robust") else 5, capsize=2.5,
                        label={"optimal": "optimal (front)", "robust": "robust (front)"}.get(kind, kind))
            if kind == "constant":
                for r, xi, yi in zip(sel, x, y):
                    ax.annotate(f"{r['pressure_pa'] / 1e6:g} MPa", (xi, yi), textcoords="offset points",
                                xytext=(4, 4), fontsize=7, color=color)
        ax.set_yscale("log")
        ax.set_title(variant + ("" if variant == "no-backlash" else
                                f" (mean +- SEM of {cmp.plan.neighbours} neighbours)"), fontsize=10)
        ax.set_xlabel("engagement time [ms]")
        ax.grid(which="both", alpha=0.3)
    axes[0, 0].set_ylabel("clonk max (RMS 300-5000 Hz, 100 ms) [rad/s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:
        axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(f"Engagement time and post-lockup clonk: {cmp.plan.params.name}")
    fig.tight_layout()
    return report.finish(fig, path)


def plot_pressures(cmp: Comparison, path: Path | None = None, after_ms: float = 10.0, ncols: int = 4):
    """Line pressure command and apply-chamber pressure of each profile's no-backlash run, side by side.

    Written to ``path``, or returned as a figure when ``path`` is None (:func:`dctctrl.report.finish`).
    """
    names = [e.name for e in cmp.plan.entries if e.name in cmp.results]
    n = max(len(names), 1)
    ncols = min(ncols, n)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.6 * ncols, 2.7 * nrows), sharex=True, sharey=True,
                             squeeze=False)
    t_end = max([1e3 * cmp.results[m].lockup["t_s"] for m in names] or [1.0]) + after_ms
    for ax, name in zip(axes.flat, names):
        r = cmp.results[name]
        t = 1e3 * r.t
        ax.plot(t, 1e-6 * r.signals["p_L"], "k--", lw=0.9, label="line p_L (command)")
        ax.plot(t, 1e-6 * r.signals["p_A"], color="C0", lw=1.0, label="apply chamber p_A")
        ax.plot(t, 1e-6 * r.signals["p_B"], color="C1", lw=0.8, label="release chamber p_B")
        ax.axvline(1e3 * r.lockup["t_s"], color="C3", lw=0.8, ls=":", label="lock-up")
        ax.set_title(f"{name}: {1e3 * r.engagement_time_s:.1f} ms", fontsize=9)
        ax.set_xlim(0, t_end)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("time since command [ms]")
    for ax in axes[:, 0]:
        ax.set_ylabel("pressure [MPa]")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle(f"Line-pressure profiles (no backlash): {cmp.plan.params.name}")
    fig.tight_layout(rect=(0, 0.05 if nrows > 1 else 0.09, 1, 1))
    return report.finish(fig, path)


def speeds_pair(cmp: Comparison) -> tuple[str, str] | str:
    """The names of constant 5 MPa and the optimal profile of closest no-backlash engagement time.

    Returns a one-line reason instead when there is no such pair.
    """
    nb = {r["name"]: r for r in _ok(cmp.rows, "no-backlash")}
    ref = constant_name(SPEEDS_REFERENCE_PA)
    if ref not in nb or ref not in cmp.results:
        return f"no speeds figure: constant {SPEEDS_REFERENCE_PA / 1e6:g} MPa is not in this comparison (or failed)"
    opt = [r for r in nb.values() if r["kind"] == "optimal" and r["name"] in cmp.results]
    if not opt:
        return "no speeds figure: no optimal profile was evaluated (run `dctctrl optimize` first)"
    t_ref = nb[ref]["engagement_time_s"]
    best = min(opt, key=lambda r: abs(r["engagement_time_s"] - t_ref))
    return ref, best["name"]


def plot_speeds(cmp: Comparison, pair: tuple[str, str], path: Path) -> None:
    """Sleeve/hub and gear speeds of the pair (the paper's Figs. 2/3), via :func:`dctctrl.studies.plot_speeds`."""
    cases = [studies.Case(name, cmp.results[name].profile.max_pressure(), "no-backlash", +1, cmp.results[name], 0.0)
             for name in pair]
    studies.plot_speeds(cases, path, f"Sleeve and gear speeds (no backlash): {pair[0]} against {pair[1]}")


def _fmt(v, spec) -> str:
    return "-" if v is None else format(v, spec)


def table_rows(rows: list[dict]) -> list[list[str]]:
    """Markdown rows: engagement [ms], clonk mean +- SEM [rad/s], second bump, lock-up impulse [N m s]."""
    out = []
    for r in rows:
        clonk = _fmt(r["clonk_max_rad_s"], ".4g")
        if r["clonk_sem_rad_s"] is not None:
            clonk += f" +- {r['clonk_sem_rad_s']:.2g}"
        out.append([r["name"], r["kind"], r["variant"],
                    "-" if r["engagement_time_s"] is None else f"{1e3 * r['engagement_time_s']:.2f}", clonk,
                    _fmt(r["second_bump_ratio"], ".3f"), _fmt(r["lockup_impulse_nms"], ".4g"),
                    "-" if r["verified"] is None else ("yes" if r["verified"] else "no"), r["runs"], r["status"]])
    return out


def backlash_checks(rows: list[dict]) -> list[dict]:
    """Each optimal profile's backlash ensembles against the constants that engage no faster.

    For every optimal profile and ensemble variant, the constant pressures whose
    no-backlash engagement time is equal or longer than the optimum's are its
    comparison set (engagement time is the no-backlash one for both: with backlash
    it moves by a few percent). The margin against a constant ``c`` is
    ``(mean_c - mean_opt) / sqrt(sem_c**2 + sem_opt**2)`` [standard errors]: positive
    when the optimum is quieter, and above :data:`dctctrl.studies.SIGNIFICANT_SE` when it is
    significantly so.

    Returns
    -------
    list of dict
        ``{"name", "variant", "clonk_max_rad_s", "clonk_sem_rad_s", "nearest"`` (the
        slower constant of closest engagement time), ``"quietest"`` (the slower
        constant of lowest mean), each ``{"name", "clonk_max_rad_s", "clonk_sem_rad_s",
        "margin_se"}`` or None, ``"beats_nearest", "beats_all"}``.
    """
    nb = {r["name"]: r for r in _ok(rows, "no-backlash")}
    out = []
    for r in _ok(rows):
        if r["kind"] != "optimal" or r["variant"] == "no-backlash" or r["name"] not in nb or r["clonk_sem_rad_s"] is None:
            continue
        t_opt = nb[r["name"]]["engagement_time_s"]
        slower = [(nb[c["name"]]["engagement_time_s"], c) for c in _ok(rows, r["variant"])
                  if c["kind"] == "constant" and c["name"] in nb and c["clonk_sem_rad_s"] is not None
                  and nb[c["name"]]["engagement_time_s"] >= t_opt]

        def against(c):
            margin = studies.margin_se(r["clonk_max_rad_s"], r["clonk_sem_rad_s"], c["clonk_max_rad_s"],
                                       c["clonk_sem_rad_s"])
            return {"name": c["name"], "clonk_max_rad_s": c["clonk_max_rad_s"],
                    "clonk_sem_rad_s": c["clonk_sem_rad_s"], "margin_se": margin}

        checks = [against(c) for _, c in sorted(slower, key=lambda tc: tc[0])]
        quietest = min(checks, key=lambda c: c["clonk_max_rad_s"]) if checks else None
        out.append({"name": r["name"], "variant": r["variant"], "clonk_max_rad_s": r["clonk_max_rad_s"],
                    "clonk_sem_rad_s": r["clonk_sem_rad_s"], "nearest": checks[0] if checks else None,
                    "quietest": quietest,
                    "beats_nearest": bool(checks) and checks[0]["margin_se"] > studies.SIGNIFICANT_SE,
                    "beats_all": bool(checks) and all(c["margin_se"] > studies.SIGNIFICANT_SE for c in checks)})
    return out


def backlash_check_rows(checks: list[dict]) -> list[list[str]]:
    """Markdown rows of :func:`backlash_checks`."""
    def cell(c):
        return "-" if c is None else (f"{c['name']}: {c['clonk_max_rad_s']:.4g} +- {c['clonk_sem_rad_s']:.2g} "
                                      f"({c['margin_se']:+.1f} SE)")
    return [[k["name"], k["variant"], f"{k['clonk_max_rad_s']:.4g} +- {k['clonk_sem_rad_s']:.2g}",
             cell(k["nearest"]), cell(k["quietest"]), "yes" if k["beats_nearest"] else "no",
             "yes" if k["beats_all"] else "no"] for k in checks]


def backlash_section(checks: list[dict]) -> str:
    """The report's section on :func:`backlash_checks` (empty without optimal profiles on an ensemble)."""
    if not checks:
        return ""
    return ("\n## Optimal profiles on the backlash model\n\nEach optimal profile's ensemble against the constant "
            "pressures of equal or longer engagement time (no backlash). Margin: the constant's mean less the "
            "optimum's, in combined standard errors; the optimum is significantly quieter above "
            f"{studies.SIGNIFICANT_SE:g}.\n\n" + report.markdown_table(BACKLASH_CHECK_HEADER, backlash_check_rows(checks))
            + "\n")


BACKLASH_CHECK_HEADER = ["optimal profile", "variant", "clonk [rad/s]", "nearest slower constant (margin)",
                         "quietest slower constant (margin)", "beats nearest", "beats all slower"]


TABLE_HEADER = ["profile", "kind", "variant", "engagement [ms]", "clonk max [rad/s]", "second bump [-]",
                "lock-up impulse [N m s]", "verified", "runs", "status"]


def spread_section(cmp: Comparison, rows: list[dict]) -> str:
    """The report's section on the spread figures (empty without a sample)."""
    if not cmp.plan.sample:
        return ""
    d = cmp.plan.distribution
    return (f"\n## Over the production spread\n\nEvery profile and variant on members 0..{len(cmp.plan.sample) - 1} "
            f"of seed {cmp.plan.seed} drawn from `{d.source}` ({', '.join(e.name for e in d.entries)}); one run "
            "per member (with the calibrated contacts a member's clonk is one draw of a chaotic rattle). "
            "`dctctrl spread` gives the full statistics.\n\n" + report.markdown_table(SPREAD_HEADER, spread_rows(rows))
            + "\n")


def robust_section(cmp: Comparison) -> str:
    """The report's first section: the robust front's verification-sample figures (empty without one)."""
    data = cmp.plan.robust_front
    if not data:
        return ""
    v = data["verification_sample"]
    rows = [[r["name"], ev, f"{f['clonk_mean_rad_s']:.3f}", f"{f['clonk_p90_rad_s']:.3f}",
             f"{1e3 * f['time_p90_s']:.1f}", f"{f['constant_clonk_mean_rad_s']:.3f}",
             f"{1e3 * f['constant_time_p90_s']:.1f}", f"{f['mean_ratio']:.2f}", f"{f['p90_ratio']:.2f}",
             "yes" if f["dominates"] else "no"]
            for r in data["front"] for ev, f in r["verification"].items()]
    return (f"## Robust design over the production spread\n\nThe robust front (`{data.get('path', 'front.json')}`): "
            f"each design minimises {data['risk']} of the clonk over {data['scenarios']['n']} scenarios of the "
            f"{data['evaluation']} model, with the {data['time_quantile']:g} quantile of its engagement time within "
            f"a constant's. Figures over the verification sample, members {v['first']}..{v['first'] + v['n'] - 1} "
            "of the distribution, which the design never saw (as `dctctrl optimize --design` measured them; the "
            "rows `robust_*` below are the same commands at nominal parameters):\n\n"
            + report.markdown_table(["design", "evaluation", "clonk mean", "p90", "time p90 [ms]",
                                     "constant's mean", "constant's time p90 [ms]", "mean ratio", "p90 ratio",
                                     "dominates"], rows) + "\n")


def summary(cmp: Comparison, out: Path) -> dict:
    """The JSON contract of ``dctctrl compare --json`` (``profile``: the row's TOML in ``out``)."""
    rows = [{**r, "profile": str(Path(out) / PROFILES_DIR / f"{r['name']}.toml")} for r in cmp.rows]
    counts = {"rows": len(rows), "ok": sum(r["status"] == "ok" for r in rows)}
    counts["failed"] = counts["rows"] - counts["ok"]
    return {"model": cmp.plan.params.name, "source": cmp.plan.params.source, "profiles": rows,
            "backlash_checks": backlash_checks(cmp.rows),
            "neighbours": cmp.plan.neighbours, "pressure_step_rel": studies.ENSEMBLE_STEP,
            "damped_contacts": dict(studies.DAMPED_CONTACTS), "options": studies.options_dict(cmp.plan.options),
            "compiled": cmp.plan.options.compiled, "counts": counts, "wall_s": cmp.wall_s, "cpu_s": cmp.cpu_s,
            "robust_front": None if not cmp.plan.robust_front else cmp.plan.robust_front.get("path"),
            "spread": None if not cmp.plan.sample else {"members": len(cmp.plan.sample), "seed": cmp.plan.seed,
                                                         "distribution": cmp.plan.distribution.source},
            "workers": cmp.workers,
            "results_dir": str(out)}


def write_report(cmp: Comparison, folder: Path, out: Path) -> dict:
    """Write the results folder into ``folder`` (the temporary sibling of ``out``); returns :func:`summary`.

    Files: ``profiles/<name>.toml`` (every evaluated profile, so each row reruns with
    ``dctctrl simulate --profile``), ``compare.csv``, ``plane.png``, ``pressures.png``,
    ``speeds.png`` (when :func:`speeds_pair` finds a pair), ``summary.json``, ``report.md``.
    """
    folder = Path(folder)
    s = summary(cmp, out)
    (folder / PROFILES_DIR).mkdir()
    for e in cmp.plan.entries:
        (folder / PROFILES_DIR / f"{e.name}.toml").write_text(
            f"# {e.kind} profile {e.name!r} of dctctrl compare ({cmp.plan.params.name}), from {e.source}\n"
            + e.profile.to_toml())
    extra = SPREAD_COLUMNS if cmp.plan.sample else []
    report.write_csv(folder / "compare.csv", [c for c, _ in CSV_COLUMNS] + [c for c, _, _ in extra],
                     [[_cell(r[k]) for _, k in CSV_COLUMNS] + [_cell(_spread_value(r, f, st)) for _, f, st in extra]
                      for r in s["profiles"]])
    plot_plane(cmp, folder / "plane.png")
    plot_pressures(cmp, folder / "pressures.png")
    pair = speeds_pair(cmp)
    if isinstance(pair, tuple):
        plot_speeds(cmp, pair, folder / "speeds.png")
        speeds = (f"Sleeve/hub and gear speeds of {pair[0]} against {pair[1]}, the optimal profile of closest "
                  "engagement time (no backlash):\n\n![speeds](speeds.png)\n")
    else:
        speeds = f"{pair[0].upper() + pair[1:]}.\n"
    report.write_json(folder / "summary.json", s)
    damped = ", ".join(f"{k} = {v:g}" for k, v in studies.DAMPED_CONTACTS.items())
    explain = {"no-backlash": "one run (after lock-up the model is linear and the clonk deterministic);",
               "backlash": f"mean and standard error of the mean (SEM) over {cmp.plan.neighbours} runs with the line "
                           f"pressure scaled by 1 + k {studies.ENSEMBLE_STEP:g} (the post-lockup rattle is chaotic);",
               "backlash-damped": f"the same ensemble with the damped contacts of "
                                  f"`{contacts.DAMPED_CONTACTS_MODEL.name}` ({damped})."}
    failed = [r for r in s["profiles"] if r["status"] != "ok"]
    (folder / "report.md").write_text(
        f"# Line-pressure profiles compared: {cmp.plan.params.name}\n\n"
        f"Parameters: `{cmp.plan.params.source}`; chamfer +; solver rtol {cmp.plan.options.rtol:g}, "
        f"atol {cmp.plan.options.atol:g}. {len(cmp.plan.entries)} profiles x {len(cmp.plan.variants)} evaluations "
        f"in {cmp.wall_s:.0f} s on {cmp.workers} worker processes ({cmp.cpu_s:.0f} s of CPU)"
        + (f"; **{len(failed)} row(s) failed** (see status)" if failed else "") + ".\n\n"
        + robust_section(cmp)
        + "".join(f"* **{v}**: {explain[v]}\n" for v in cmp.plan.variants) + "\n"
        "![engagement time against clonk](plane.png)\n\n"
        + report.markdown_table(TABLE_HEADER, table_rows(s["profiles"]))
        + "\nClonk: RMS of the band-passed (300-5000 Hz) propshaft element speeds over 100 ms after lock-up, the "
        "largest element. Second bump: peak sleeve force in dog indexing over that in blocking (target <= 1/3).\n\n"
        + backlash_section(s["backlash_checks"])
        + spread_section(cmp, s["profiles"])
        + "![pressure traces](pressures.png)\n\n" + speeds
        + f"\nEvery profile is in [{PROFILES_DIR}/]({PROFILES_DIR}/): `dctctrl simulate --profile "
        f"{PROFILES_DIR}/NAME.toml [--backlash --neighbours {cmp.plan.neighbours}]` reruns a row (the damped rows "
        "need a copy of the model with the contact dampings above).\n\n"
        "Data: [compare.csv](compare.csv), [summary.json](summary.json)\n")
    return s


__all__ = ["DEFAULT_NEIGHBOURS", "DEFAULT_PRESSURES_PA", "DEFAULT_SHIPPED", "VARIANTS", "Comparison", "Entry", "Job",
           "OptimalProfile", "Plan", "aggregate", "make_plan", "run", "run_job", "summary", "write_report"]


# calling the module runs the Python API's workflow of the same name (dctctrl.api.compare)
from dctctrl.workflows import callable_module  # noqa: E402 - the module is complete here

callable_module(__name__)
