"""The Python API: the three workflows of the command line, as functions that return results.

=============================================  ====================  ==================
call                                           returns               command line
=============================================  ====================  ==================
``simulate(model, profile, variant=...)``      :class:`Engagement`   ``dctctrl simulate``
``optimize(model, max_time=..., front=...)``   :class:`Front`        ``dctctrl optimize``
``compare(model, profiles, quick=...)``        :class:`Comparison`   ``dctctrl compare``
``saved_front(model)``                         :class:`Front`        (the front ``compare`` uses)
``spread(model, profiles, n=..., front=...)``  :class:`SpreadStudy`  ``dctctrl spread``
``robust_optimize(model, at=..., ...)``        :class:`RobustFront`  ``dctctrl optimize --design backlash-damped``
``saved_robust_front(model)``                  :class:`RobustFront`  (the robust front ``compare`` shows)
=============================================  ====================  ==================

Each function takes the arguments of its command, under the option's name
(``--max-time`` is ``max_time``, ``--backlash`` is ``variant="backlash"``), and the
command calls it, so a script and the command line give the same numbers. Every
result has ``summary()`` (the command's ``--json`` object), ``columns()`` (plain
named columns of NumPy arrays: ``pandas.DataFrame(result.columns())`` if you have
pandas) and ``plot()`` (a matplotlib figure; ``plot(path=...)`` writes a file).

``import dctctrl`` makes them available as ``dctctrl.simulate``, ``dctctrl.optimize``
and ``dctctrl.compare``. Those three names are also the modules that implement the
workflows (:class:`dctctrl.simulate.Simulator`, :func:`dctctrl.ocp.front`,
:func:`dctctrl.compare.run`); each module is callable, and calling it calls the
function of the same name here (:mod:`dctctrl.workflows`). So both
``dctctrl.simulate("reference", "5MPa")`` and ``dctctrl.simulate.Simulator`` work,
and ``from dctctrl.api import simulate`` gives the plain function.

Models and profiles are given as on the command line: a model is a name in
``models/`` (``"reference"``), a TOML path or a loaded
:class:`~dctctrl.params.PowertrainParams`; a profile is a pressure (``"5MPa"``,
``"20bar"``, or a number in Pa), a name in ``controllers/`` (``"two_level"``), a
TOML path or a :class:`~dctctrl.profiles.Profile`. Bad input raises
:class:`~dctctrl.errors.InputError` with the one line the command prints.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from dctctrl import compare as compare_mod
from dctctrl import params, report, studies
from dctctrl import profiles as pressure_profiles
from dctctrl.errors import InputError
from dctctrl.outdir import check_target
from dctctrl.simulate import Options, Result, Simulator

#: Where the commands write their results folders, relative to the working directory.
RESULTS_DIR = Path("results")


# ----------------------------------------------------------------------------- arguments


def load_model(model=None) -> params.PowertrainParams:
    """A model argument as loaded parameters.

    Parameters
    ----------
    model : str, Path, PowertrainParams or None
        A name in ``models/`` (``"reference"``), a TOML file, already loaded parameters,
        or None for the reference model.

    Raises
    ------
    InputError
        The file is missing, malformed or out of range (one line naming the field and the file).
    """
    if isinstance(model, params.PowertrainParams):
        return model
    return params.load(params.resolve_model(model))


def load_profile(profile, p: params.PowertrainParams | None = None) -> pressure_profiles.Profile:
    """A profile argument as a line-pressure profile, checked against the actuator limit of ``p``.

    Parameters
    ----------
    profile : str, Path, float or Profile
        A pressure (``"5MPa"``, ``"20bar"``, a number in Pa), a name in ``controllers/``,
        a profile TOML file, or a :class:`~dctctrl.profiles.Profile`.
    p : PowertrainParams, optional
        The model whose ``actuator.p_max`` [Pa] bounds the profile.

    Raises
    ------
    InputError
        A malformed pressure or profile file, or a pressure above ``actuator.p_max``.
    """
    if isinstance(profile, str) and not profile.strip():
        raise InputError("profile: empty; give a pressure (e.g. '2MPa'), a profile of controllers/ or a TOML file")
    if isinstance(profile, pressure_profiles.Profile):
        prof, where = profile, profile.source
    elif isinstance(profile, (str, Path)) and (str(profile).endswith(".toml")
                                              or pressure_profiles.resolve_profile(profile).exists()):
        prof = pressure_profiles.load_profile(pressure_profiles.resolve_profile(profile))
        where = prof.source
    elif isinstance(profile, str) and profile.strip()[:1] not in "0123456789.+-":
        names = ", ".join(sorted(f.stem for f in pressure_profiles.CONTROLLERS_DIR.glob("*.toml")))
        raise InputError(f"profile: {profile!r} is neither a pressure (e.g. '2MPa'), a profile of controllers/ "
                         f"({names}) nor a TOML file")
    else:
        prof = pressure_profiles.from_pressure(pressure_profiles.parse_pressure(profile, "profile"))
        where = "profile"
    if p is not None:
        pressure_profiles.check_limit(prof, p.actuator.p_max, where)
    return prof


def _chamfer(chamfer) -> int:
    if chamfer in ("+", +1):
        return +1
    if chamfer in ("-", -1):
        return -1
    raise InputError(f"chamfer: {chamfer!r} must be '+' or '-'")


# ----------------------------------------------------------------------------- simulate


@dataclass
class Engagement(Result):
    """One simulated engagement (:class:`dctctrl.simulate.Result`) with the API's views of it.

    Attributes
    ----------
    neighbours : dict or None
        With ``simulate(..., neighbours=N)``: the clonk's spread over the N runs with the
        line pressure scaled by ``1 + k 1e-5`` (:func:`dctctrl.studies.neighbours`).
    """

    neighbours: dict | None = field(default=None, repr=False)

    @classmethod
    def of(cls, res: Result, neighbours: dict | None = None) -> Engagement:
        """The engagement of a simulator's result."""
        return cls(**{f.name: getattr(res, f.name) for f in fields(Result)}, neighbours=neighbours)

    def summary(self) -> dict:
        """The ``dctctrl simulate --json`` object (without ``results_dir``): times [s], clonk [rad/s], stages."""
        out = super().summary()
        if self.neighbours:
            out["neighbours"] = self.neighbours
        return out

    def columns(self) -> dict:
        """Time ``t`` [s] and every named signal, as equal-length NumPy arrays (units in :attr:`units`)."""
        return {"t": self.t, **self.signals}

    def plot(self, kind: str = "engagement", path: str | Path | None = None):
        """A figure of the run.

        Parameters
        ----------
        kind : {"engagement", "spectra"}
            ``engagement``: sleeve/hub and gear speeds, sleeve travel, forces and pressures
            with the stages shaded (the paper's Figs. 2/3); ``spectra``: the propshaft
            element speed spectra over 100 ms after lock-up (Figs. 4/5).
        path : str or Path, optional
            Write the figure there (PNG, SVG, PDF by suffix) instead of returning it.
        """
        draw = {"engagement": report.plot_engagement, "spectra": report.plot_spectra}
        if kind not in draw:
            raise InputError(f"plot: kind {kind!r} must be one of {', '.join(draw)}")
        return draw[kind](self, None if path is None else Path(path))

    def write(self, folder: str | Path, summary: dict | None = None, formats=("npz",)) -> list[str]:
        """Write the files of ``dctctrl simulate`` into ``folder``; returns their names.

        ``trajectories.npz`` (and ``.csv`` / ``.mat`` with ``formats``), ``engagement.png``,
        ``spectra.png``, ``summary.json`` (``summary``, default :meth:`summary`) and ``report.md``.
        """
        folder = Path(folder)
        summary = self.summary() if summary is None else summary
        files = report.save_trajectories(self, folder, tuple(formats))
        self.plot("engagement", folder / "engagement.png")
        self.plot("spectra", folder / "spectra.png")
        report.write_json(folder / "summary.json", summary)
        (folder / "report.md").write_text(report.engagement_report(self, summary, files + ["summary.json"]))
        return files + ["engagement.png", "spectra.png", "summary.json", "report.md"]


def simulate(model=None, profile="2MPa", *, variant: str = "no-backlash", chamfer="+", rtol: float = Options.rtol,
             atol: float = Options.atol, compiled: bool = False, integrator: str = Options.engaged, neighbours: int = 0,
             progress=None) -> Engagement:
    """Simulate one synchronizer engagement, as ``dctctrl simulate``.

    Parameters
    ----------
    model : str, Path or PowertrainParams, optional
        The powertrain (default: the reference model); see :func:`load_model`.
    profile : str, float or Profile
        The line-pressure command: ``"5MPa"``, a number [Pa], a name in ``controllers/``,
        a TOML file or a Profile (default 2 MPa); see :func:`load_profile`.
    variant : {"no-backlash", "backlash"}
        The model variant (``--backlash``).
    chamfer : {"+", "-"}
        Dog chamfer alignment (the paper's lambda).
    rtol, atol : float
        CVODES relative and absolute tolerance.
    compiled : bool
        Run the stage functions as C, compiled once per machine (same numbers, faster).
    integrator : {"exact", "exact-python", "cvodes"}
        How the engaged stage after lock-up is integrated (:attr:`dctctrl.simulate.Options.engaged`).
    neighbours : int
        0, or N >= 2: also run N - 1 neighbours with the line pressure scaled by
        ``1 + k 1e-5`` and report the clonk's spread (the backlash rattle is chaotic).
    progress : callable(str), optional
        Called with one line per finished neighbour run.

    Returns
    -------
    Engagement
        Named signals on one time base, stages, events; ``summary()["engagement_time_s"]`` [s],
        ``summary()["clonk"]["max_rad_s"]`` [rad/s].

    Raises
    ------
    InputError
        Bad model, profile or option (one line).
    SolverError
        The integration failed (where, and what to try).
    """
    p = load_model(model)
    prof = load_profile(profile, p)
    side = _chamfer(chamfer)
    if neighbours and (int(neighbours) != neighbours or neighbours < 2):
        raise InputError(f"neighbours: {neighbours!r}; a spread needs at least 2 runs (0: none)")
    sim = Simulator(p, prof, variant, Options(rtol=rtol, atol=atol, compiled=compiled, engaged=integrator))
    runs = [sim.run(side)]
    for k in range(1, int(neighbours)):
        runs.append(sim.run(side, profile=prof.scaled(studies.neighbour_factor(prof, k, neighbours,
                                                                               p.actuator.p_max))))
        if progress:
            progress(f"neighbour {k}: clonk max {runs[-1].clonk().max_rad_s:.4g} rad/s")
    return Engagement.of(runs[0], studies.neighbours(runs) if neighbours else None)


# ----------------------------------------------------------------------------- optimize

#: ``Front.columns()``: column name -> the key path in a front row.
FRONT_COLUMNS = {"max_time_s": ("max_time_s",), "engagement_time_s": ("engagement_time_s",),
                 "clonk_max_rad_s": ("clonk_max_rad_s",),
                 "predicted_engagement_time_s": ("predicted", "engagement_time_s"),
                 "predicted_clonk_max_rad_s": ("predicted", "clonk_max_rad_s"), "verified": ("verified",),
                 "second_bump_ratio": ("second_bump_ratio",), "lockup_impulse_nms": ("lockup_impulse_nms",)}


@dataclass
class Front:
    """The optimiser's front: minimum clonk for each engagement-time bound, verified by simulation.

    Attributes
    ----------
    params : PowertrainParams
        The model it was computed for.
    rows : list of dict
        One per bound, shortest first: ``max_time_s``, simulated ``engagement_time_s`` [s] and
        ``clonk_max_rad_s`` [rad/s], ``predicted`` (the OCP's pair), ``verified``, ``profile``
        (its TOML: a file of a saved front, or the name it gets in a written folder).
    baselines : list of dict
        Constant 1-5 and 10 MPa: ``pressure_pa``, ``engagement_time_s``, ``clonk_max_rad_s``.
    points : list of dctctrl.ocp.FrontPoint
        The solutions and verification runs, when computed here; empty for a saved front.
    source : Path or None
        The ``front.json`` a saved front was read from.
    data : dict
        The whole ``--json`` object (bounds on the sleeve force, solve times, rate limit).
    """

    params: params.PowertrainParams
    rows: list
    baselines: list
    points: list = field(default_factory=list, repr=False)
    source: Path | None = None
    data: dict = field(default_factory=dict, repr=False)

    def summary(self) -> dict:
        """The ``dctctrl optimize --json`` object (without ``results_dir``)."""
        return self.data

    def columns(self) -> dict:
        """One NumPy array per :data:`FRONT_COLUMNS` entry, a row per bound (None as NaN)."""
        def get(row, keys):
            for k in keys:
                row = row.get(k) if isinstance(row, dict) else None
            return np.nan if row is None else row
        return {name: np.array([get(r, keys) for r in self.rows]) for name, keys in FRONT_COLUMNS.items()}

    def profile(self, i: int) -> pressure_profiles.Profile:
        """The optimal line-pressure profile of row ``i`` (a :class:`~dctctrl.profiles.PiecewiseLinear`)."""
        if self.points:
            return self.points[i].solution.profile
        return pressure_profiles.load_profile(Path(self.rows[i]["profile"]))

    def nearest(self, engagement_time_s: float) -> int:
        """The index of the verified row whose engagement time is closest to ``engagement_time_s`` [s]."""
        ok = [i for i, r in enumerate(self.rows) if r["verified"]]
        if not ok:
            raise InputError(f"{self.source or self.params.name}: the front has no verified point")
        return min(ok, key=lambda i: abs(self.rows[i]["engagement_time_s"] - engagement_time_s))

    def plot(self, path: str | Path | None = None):
        """The front beside the constant-pressure points (engagement time [ms] against clonk [rad/s])."""
        from dctctrl.optimize import plot_front

        return plot_front(self.rows, self.baselines, self.params.name, None if path is None else Path(path))

    def write(self, folder: str | Path, out: str | Path) -> dict:
        """Write the files of ``dctctrl optimize`` into ``folder`` (renamed to ``out`` by the caller).

        Needs the solutions: a front computed by :func:`optimize`, not a saved one.
        """
        from dctctrl import optimize as optimize_mod

        if not self.points:
            raise InputError(f"{self.source}: a saved front is already written; copy its folder")
        return optimize_mod.write(self.params, self.points, self.baselines, Path(folder), Path(out))


def optimize(model=None, max_time: float | None = None, *, front: int | None = None, knots: int = 20,
             max_second_bump: float | None = None, max_sleeve_force: float | None = None, max_iter: int = 40,
             workers: int = 2, verbose: bool = False, progress: bool | None = None) -> Front:
    """Optimal line-pressure profiles of the no-backlash model, as ``dctctrl optimize``.

    Minimum post-lockup clonk subject to an engagement-time bound, the command piecewise
    linear within ``[0, p_max]`` and the regulator's rate limit; every optimum re-simulated
    and marked verified when time and clonk agree within 2% and 10%.

    Parameters
    ----------
    model : str, Path or PowertrainParams, optional
        The powertrain (default: the reference model).
    max_time : float, optional
        One optimum: engagement time <= ``max_time`` [s].
    front : int, optional
        ``front`` bounds spaced between constant 10 MPa's and 1 MPa's engagement times.
        Neither: one bound at each constant 1-5 and 10 MPa's engagement time (several
        minutes on two cores).
    knots : int
        Knots of the piecewise-linear command.
    max_second_bump : float, optional
        Bound on the second-bump ratio [-] (peak sleeve force in dog indexing over that in blocking).
    max_sleeve_force : float, optional
        Bound on the peak sleeve axial force up to lock-up [N].
    max_iter : int
        Trust-region iterations per start.
    workers : int
        Processes that solve a bound's warm starts at once (1: in this process).
    verbose : bool
        One line per trust-region iteration on stderr.
    progress : bool, optional
        Progress on stderr (default: yes; a bar on a terminal, a line per bound phase elsewhere).

    Raises
    ------
    InputError
        Both ``max_time`` and ``front``, or a bound below the fastest engagement (one line).
    """
    from dctctrl import ocp
    from dctctrl import optimize as optimize_mod
    from dctctrl.progress import Progress

    p = load_model(model)
    if max_time is not None and front is not None:
        raise InputError("give either --max-time or --front, not both")
    bases = optimize_mod.baselines(p)
    times = sorted(b["engagement_time_s"] for b in bases)
    if max_time is not None:
        bounds = [float(max_time)]
    else:
        bounds = times if front is None else list(np.geomspace(times[0], times[-1], int(front)))
    with Progress(len(bounds), "optimize", "point", enabled=progress is not False) as bar:

        def report_phase(i, n, bound, phase):
            if i > bar.done:
                bar.step(f"bound {bounds[i - 1] * 1e3:.1f} ms done", n=i - bar.done)
            bar.status(f"bound {bound * 1e3:.1f} ms: {phase}")

        points = ocp.front(p, bounds, ocp.HybridShooting(knots=knots), progress=report_phase, verbose=verbose,
                           max_iter=max_iter, constants={b["engagement_time_s"]: b["pressure_pa"] for b in bases},
                           workers=workers, max_second_bump=max_second_bump, max_sleeve_force_n=max_sleeve_force)
        bar.step(f"bound {bounds[-1] * 1e3:.1f} ms done", n=len(bounds) - bar.done)
    data = optimize_mod.summary(p, points, Path("."), bases)
    return Front(p, data["front"], bases, points, None, data)


def saved_front(model=None, path: str | Path | None = None) -> Front:
    """The front ``dctctrl compare`` uses: saved by ``dctctrl optimize`` here, or shipped.

    Parameters
    ----------
    model : str, Path or PowertrainParams, optional
        The powertrain (default: the reference model).
    path : str or Path, optional
        A ``front.json``. Default: the first of
        ``results/optimize/<model>-no-backlash/front.json`` (below the working directory) and
        ``controllers/optimal/<model>/front.json`` computed for these parameter values.

    Raises
    ------
    InputError
        No such front, or the file is not the optimiser's JSON (one line naming the file
        and the field).
    """
    from dctctrl import optimize as optimize_mod

    p = load_model(model)
    candidates = [Path(path)] if path is not None else _front_files(p)
    for candidate in candidates:
        rows = optimize_mod.current_front(candidate, p)
        if rows is not None:
            data = optimize_mod.read_front(candidate, p)
            return Front(p, rows, data.get("baselines", []), [], candidate, data)
    raise InputError(f"{candidates[0]}: no optimal front saved for model {p.name!r} with these parameter values; "
                     "run dctctrl optimize")


def saved_robust_front(model=None, path: str | Path | None = None) -> RobustFront | None:
    """The robust front ``dctctrl compare`` shows: saved by ``dctctrl optimize --design backlash-damped`` here,
    or shipped (``controllers/robust/<model>/``); None when there is none for these parameter values.

    Raises
    ------
    InputError
        ``path`` is given and is not a robust front of this model (one line naming the file).
    """
    from dctctrl import optimize as optimize_mod
    from dctctrl import robust_front
    from dctctrl.resources import package_dir

    p = load_model(model)
    candidates = [Path(path)] if path is not None else [
        RESULTS_DIR / "optimize" / f"{p.name}-robust-backlash-damped" / "front.json",
        package_dir("dctctrl.controllers") / "robust" / p.name / "front.json"]
    for candidate in candidates:
        if not candidate.is_file():
            continue
        data = robust_front.read(candidate)
        if data.get("model") == p.name and data.get("model_sha256") == optimize_mod.model_digest(p):
            return RobustFront(p, [], candidate.parent, data)
        if path is not None:
            raise InputError(f"{candidate}: a robust front of another model or other parameter values")
    return None


def _front_files(p: params.PowertrainParams) -> list[Path]:
    from dctctrl.resources import package_dir

    return [RESULTS_DIR / "optimize" / f"{p.name}-no-backlash" / "front.json",
            package_dir("dctctrl.controllers") / "optimal" / p.name / "front.json"]


# ----------------------------------------------------------------------------- compare


@dataclass
class Comparison(compare_mod.Comparison):
    """Profiles evaluated on three model variants (:class:`dctctrl.compare.Comparison`), with the API's views."""

    @classmethod
    def of(cls, cmp: compare_mod.Comparison) -> Comparison:
        """The comparison of :func:`dctctrl.compare.run`."""
        return cls(**{f.name: getattr(cmp, f.name) for f in fields(compare_mod.Comparison)})

    def summary(self, out: str | Path = RESULTS_DIR / "compare") -> dict:
        """The ``dctctrl compare --json`` object; each row's ``profile`` is its TOML below ``out``."""
        return compare_mod.summary(self, Path(out))

    def columns(self) -> dict:
        """One list per ``compare.csv`` column (SI units in the names), a row per profile and variant."""
        return {name: [r.get(key) for r in self.rows] for name, key in compare_mod.CSV_COLUMNS if key != "profile"}

    def plot(self, kind: str = "plane", path: str | Path | None = None):
        """A figure: ``plane`` (engagement time against clonk per variant) or ``pressures`` (the traces)."""
        draw = {"plane": compare_mod.plot_plane, "pressures": compare_mod.plot_pressures}
        if kind not in draw:
            raise InputError(f"plot: kind {kind!r} must be one of {', '.join(draw)}")
        return draw[kind](self, None if path is None else Path(path))

    def write(self, folder: str | Path, out: str | Path) -> dict:
        """Write the files of ``dctctrl compare`` into ``folder`` (renamed to ``out``); returns :meth:`summary`."""
        return compare_mod.write_report(self, Path(folder), Path(out))


def compare(model=None, profiles=(), *, quick: bool = False, neighbours: int | None = None, workers: int = 2,
            compiled: bool = False, integrator: str = Options.engaged, optimal=None, variants=None,
            progress: bool | None = None, spread: int = 0, seed: int = 1,
            spread_file: str | Path | None = None) -> Comparison:
    """Line-pressure profiles compared on the no-backlash, backlash and damped-contact models, as ``dctctrl compare``.

    Parameters
    ----------
    model : str, Path or PowertrainParams, optional
        The powertrain, a parameter file (default: the reference model).
    profiles : sequence, optional
        Profiles evaluated besides the default set (constant 1-5 and 10 MPa, the step,
        ramp, two-level and table profiles of ``controllers/``): names in
        ``controllers/`` or TOML files, each a row named after its file stem.
    quick : bool
        The small set: 2 and 5 MPa, two-level and the first optimum; no damped contacts,
        4 neighbours.
    neighbours : int, optional
        Runs per backlash ensemble (default 16, with ``quick`` 4).
    workers : int
        Local worker processes.
    compiled : bool
        C stage functions (compiled once per machine).
    integrator : {"exact", "exact-python", "cvodes"}
        How the engaged stage after lock-up is integrated (:attr:`dctctrl.simulate.Options.engaged`).
    optimal : Front, optional
        The optimal profiles to add (default: :func:`saved_front`; none saved: one optimum
        at constant 5 MPa's engagement time is computed and saved, a minute or two).
    variants : sequence of str, optional
        Evaluations of :data:`dctctrl.compare.VARIANTS` to run (default: all three, or
        no-backlash and backlash with ``quick``).
    progress : bool, optional
        Progress on stderr (default: yes; a bar on a terminal, a line per finished row elsewhere).
    spread, seed, spread_file :
        Also run every row on members ``0 .. spread - 1`` of ``seed`` of the production spread
        (``spread_file``, default ``models/spread.toml``; :mod:`dctctrl.spread`); 0: none.

    Raises
    ------
    InputError
        A malformed or over-limit profile (before any run), fewer than 2 neighbours, a bad
        distribution file or a refused member of its sample.
    """
    from dctctrl import spread as spread_mod

    p = load_model(model)
    opts = Options(compiled=compiled, engaged=integrator)
    extra = [str(each) for each in profiles]
    dist = spread_mod.load(spread_mod.resolve(spread_file), p) if spread else None
    sample = {"spread_n": spread, "seed": seed, "distribution": dist}
    # the open-loop set is checked first: bad input stops before any optimum is computed
    compare_mod.make_plan(p, [], quick=quick, neighbours=neighbours, options=opts, extra=extra, **sample)
    front = optimal if optimal is not None else _saved_or_computed(p)
    if front.source is None:
        raise InputError("optimal: compare reads the optimal profiles from their files; give a saved front "
                         "(saved_front, or one written by Front.write)")
    found = [compare_mod.OptimalProfile(f"optimal_{Path(r['profile']).stem}", Path(r["profile"]), bool(r["verified"]))
             for r in (front.rows[:1] if quick else front.rows)]
    robust = None if quick else saved_robust_front(p)
    if robust is not None:
        found += [compare_mod.OptimalProfile(r["name"], robust.out / r["profile"],
                                             all(f["dominates"] for f in r["verification"].values()), "robust")
                  for r in robust.data["front"]]
    plan = compare_mod.make_plan(p, found, quick=quick, neighbours=neighbours, options=opts, extra=extra, **sample)
    if robust is not None:
        plan = replace(plan, robust_front={**robust.data, "path": str(robust.out / "front.json")})
    if variants is not None:
        unknown = [v for v in variants if v not in compare_mod.VARIANTS]
        if unknown or not variants:
            raise InputError(f"variants: {unknown or 'none'}; give some of {', '.join(compare_mod.VARIANTS)}")
        plan = replace(plan, variants=tuple(v for v in compare_mod.VARIANTS if v in variants))
    return Comparison.of(compare_mod.run(plan, workers=workers, progress=progress))


def _saved_or_computed(p: params.PowertrainParams) -> Front:
    """:func:`saved_front`, or one optimum at constant 5 MPa's engagement time, computed and saved."""
    from dctctrl import ocp
    from dctctrl import optimize as optimize_mod

    for path in _front_files(p):
        if optimize_mod.current_front(path, p) is not None:
            return saved_front(p, path)
    saved = _front_files(p)[0]
    print(f"no saved optimal front for {p.name}: computing one optimum at constant 5 MPa's engagement time "
          f"(saved to {saved.parent})", file=sys.stderr, flush=True)
    check_target(saved.parent)
    bases = optimize_mod.baselines(p)
    five = next(b for b in bases if b["pressure_pa"] == 5e6)
    points = ocp.front(p, [five["engagement_time_s"]])
    with report.results_folder(saved.parent) as tmp:
        optimize_mod.write(p, points, bases, tmp, saved.parent)
    return saved_front(p, saved)


# ----------------------------------------------------------------------------- spread


@dataclass
class SpreadStudy:
    """Profiles over a sample of the production spread (:mod:`dctctrl.spread`): the summary, the plan, every run.

    Attributes
    ----------
    plan : dctctrl.spread.Plan
    rows : list of dict
        Every run, as in ``spread.csv`` (strings, as read back).
    out : Path
        The results folder the runs were written to (and resume from).
    """

    plan: object
    rows: list
    out: Path
    _summary: dict = field(repr=False, default_factory=dict)

    def summary(self) -> dict:
        """The JSON contract of ``dctctrl spread --json``."""
        return self._summary

    def columns(self) -> dict:
        """One entry per profile and evaluation: the clonk's and the engagement time's mean, median and p90."""
        st = self._summary["statistics"]
        out = {"profile": np.array([x["profile"] for x in st]), "evaluation": np.array([x["evaluation"] for x in st]),
               "baseline": np.array([x["baseline"] or "" for x in st])}
        for key, unit in (("clonk_max_rad_s", "rad_s"), ("engagement_time_s", "s")):
            for stat in ("mean", "sem", "median", "p90"):
                out[f"{key.removesuffix('_' + unit)}_{stat}_{unit}"] = np.array(
                    [np.nan if x[key][stat] is None else x[key][stat] for x in st])
        out["beats_baseline_share"] = np.array([np.nan if x["beats_baseline_share"] is None
                                                else x["beats_baseline_share"] for x in st])
        return out

    def plot(self, path: str | Path | None = None):
        """Box plots of clonk and engagement time per profile (``spread.png``); the figure, or written to ``path``."""
        from dctctrl import spread as spread_mod

        return spread_mod.plot(self.plan, self.rows, path)


def spread(model=None, profiles=(), *, front: bool = False, spread_file: str | Path | None = None, n: int = 64,
           seed: int = 1, evaluations=("no-backlash", "backlash-damped"), baseline: str = "equal-time",
           workers: int | None = None, scheduler: str | None = None, compiled: bool = False,
           out: str | Path | None = None, progress: bool | None = None) -> SpreadStudy:
    """Profiles judged over a verification sample of the production spread, as ``dctctrl spread``.

    Parameters
    ----------
    model : str, Path or PowertrainParams, optional
        The powertrain (default: the reference model); a loaded set must come from its file.
    profiles : sequence of str
        Pressures (``"5MPa"``), names in ``controllers/`` or profile files.
    front : bool
        Add every profile of the saved optimal front (:func:`saved_front`).
    spread_file : str or Path, optional
        The distribution (default ``models/spread.toml``).
    n, seed : int
        The sample: members ``0 .. n - 1`` of ``seed``.
    evaluations : sequence of str
        Of ``no-backlash``, ``backlash`` (calibrated contacts) and ``backlash-damped``.
    baseline : str
        ``"equal-time"``, ``"none"`` or a pressure (``"5MPa"``).
    workers, scheduler :
        Local worker processes (default 2), or a Dask scheduler address.
    compiled : bool
        C stage functions (compiled once per machine).
    out : str or Path, optional
        The results folder (default ``results/spread/<model>``): runs already in it are kept.
    progress : bool, optional
        The progress bar on stderr (default: on a terminal).

    Raises
    ------
    InputError
        Bad input (one line naming the file and the field); ``dctctrl.sweep.SweepStopped``
        on an interrupt, with the finished runs kept.
    """
    from dctctrl import spread as spread_mod
    from dctctrl import sweep

    p = load_model(model)
    dist = spread_mod.load(spread_mod.resolve(spread_file), p)
    named = spread_mod.parse_profiles([str(x) for x in profiles], p)
    if front:
        named += [(f"optimal_{Path(r['profile']).stem}", pressure_profiles.load_profile(r["profile"]))
                  for r in saved_front(p).rows]
    out = Path(out) if out is not None else RESULTS_DIR / "spread" / p.name
    check_target(out)
    plan = spread_mod.make_plan(p, named, dist, n=n, seed=seed, evaluations=evaluations, baseline=baseline,
                                compiled=compiled, log=studies.log)
    summary = spread_mod.run(plan, out, workers=workers, scheduler=scheduler, progress=progress)
    rows = sweep.read_rows(out / spread_mod.SPREAD_CSV)[1]
    return SpreadStudy(plan, rows, out, summary)


# ----------------------------------------------------------------------------- robust design


@dataclass
class RobustFront:
    """Robust designs at constants' engagement-time bounds, verified on a sample they never saw.

    Attributes
    ----------
    params : PowertrainParams
    points : list of dctctrl.ocp.robust.FrontPoint
        The designs (empty for a saved front).
    out : Path
        The results folder (``front.json``, ``profiles/``, ``verification/``).
    data : dict
        The ``--json`` object (:mod:`dctctrl.robust_front`).
    """

    params: params.PowertrainParams
    points: list
    out: Path
    data: dict = field(repr=False, default_factory=dict)

    def summary(self) -> dict:
        return self.data

    def columns(self) -> dict:
        """One entry per design and evaluation of the verification sample (``front.csv``'s columns)."""
        from dctctrl import robust_front

        rows = [{"name": r["name"], "schedule": r["schedule"], "at_constant_pa": r["at_constant_pa"],
                 "design_max_time_s": r["design_max_time_s"], "evaluation": ev, **f}
                for r in self.data["front"] for ev, f in r["verification"].items()]
        keys = [k for k in robust_front.FRONT_HEADER if k != "profile"]
        return {k: np.array([np.nan if r[k] is None else r[k] for r in rows]) for k in keys}

    def profile(self, i: int) -> pressure_profiles.Profile:
        """The command of design ``i``."""
        return pressure_profiles.load_profile(self.out / self.data["front"][i]["profile"])

    def plot(self, path: str | Path | None = None):
        """Mean clonk against the time quantile over the verification sample (``front.png``)."""
        from dctctrl import robust_front

        return robust_front.plot_front(self.data, path)


ROBUST_PRESSURES_PA = (1e6, 2e6, 3e6, 4e6, 5e6, 10e6)


def robust_optimize(model=None, *, at=ROBUST_PRESSURES_PA, design: str = "backlash-damped", schedule: str = "event",
                    spread_file: str | Path | None = None, scenarios: int = 12, first: int = 64, seed: int = 1,
                    generations: int = 12, popsize: int | None = None, risk_alpha: float = 0.75,
                    risk_weight: float = 0.5, time_quantile: float = 0.9, verify_n: int = 64,
                    verify_evaluations=("backlash-damped", "no-backlash"), workers: int = 2,
                    scheduler: str | None = None, compiled: bool = False, out: str | Path | None = None,
                    progress: bool | None = None) -> RobustFront:
    """Robust line-pressure commands, as ``dctctrl optimize --design backlash-damped``.

    At each constant pressure of ``at`` [Pa], the command of the ``schedule`` family
    (``"event"``, ``"time"`` or ``"both"``; :mod:`dctctrl.ocp.families`) that minimises
    ``(1 - risk_weight) mean + risk_weight CVaR_risk_alpha`` of the clonk over the design
    scenarios (members ``first .. first + scenarios - 1`` of ``seed``, on the ``design``
    evaluation), with the ``time_quantile`` quantile of the engagement time within the
    constant's there; then every design and constant on the verification sample (members
    ``0 .. verify_n - 1``) for ``verify_evaluations``. ``generations`` CMA-ES generations
    of ``popsize`` commands each (:func:`dctctrl.ocp.robust.design`).

    Raises
    ------
    InputError
        Bad input (one line naming the option or the file).
    """
    from dctctrl import robust_front, sweep
    from dctctrl.ocp import families, robust
    from dctctrl.ocp import risk as risk_mod
    from dctctrl import spread as spread_mod
    from dctctrl.progress import Progress

    p = load_model(model)
    dist = spread_mod.load(spread_mod.resolve(spread_file), p)
    kinds = ("event", "time") if schedule == "both" else (schedule,)
    for kind in kinds:
        families.family(kind, p, 1.0)  # a bad --schedule stops before any work
    pressures = [float(x) for x in at]
    for x in pressures:
        pressure_profiles.check_limit(pressure_profiles.constant(x), p.actuator.p_max, f"--at (actuator.p_max of {p.source})")
    for name, value in (("--generations", generations), ("--verify", verify_n)):
        if isinstance(value, bool) or not isinstance(value, int) or value < (1 if name == "--generations" else 2):
            raise InputError(f"{name} {value!r} must be an integer >= {1 if name == '--generations' else 2}")
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise InputError(f"--first {first!r} must be an integer >= 0")
    if first < verify_n:
        raise InputError(f"--first {first}: the design scenarios must not overlap the verification sample "
                         f"(members 0..{verify_n - 1} of seed {seed}); use --first >= {verify_n}")
    risk = risk_mod.RiskMeasure(risk_alpha, risk_weight)
    robust.RobustObjective(1.0, time_quantile, risk)  # a bad --time-quantile stops here
    scen = robust.Scenarios(p, dist, design, scenarios, first, seed, compiled)
    for ev in verify_evaluations:
        if ev not in spread_mod.MODEL_VARIANTS:
            raise InputError(f"--verify-model-variant {ev!r} is not one of {', '.join(spread_mod.MODEL_VARIANTS)}")
    out = Path(out) if out is not None else RESULTS_DIR / "optimize" / f"{p.name}-robust-{design}"
    check_target(out)
    points = []
    total = len(kinds) * len(pressures) * int(generations)
    with sweep.make_engine(workers, scheduler) as engine:
        runner = robust.ScenarioRunner(scen, engine)
        with Progress(total, "robust design", "generation", enabled=progress is not False) as bar:
            def report_gen(i, n, p_pa, g, gens, best):
                bar.step(f"{kind} at {p_pa / 1e6:g} MPa: generation {g}/{gens}, risk {best.risk:.4f} rad/s, "
                         f"time quantile {best.time_quantile_s * 1e3:.2f} ms")

            for kind in kinds:
                points += robust.front(lambda T, kind=kind: families.family(kind, p, T), runner, pressures, risk,
                                       time_quantile, generations, popsize, seed, report_gen)
    settings = {"evaluation": design, "distribution": str(dist.source),
                "scenarios": {"n": scenarios, "first": first, "seed": seed}, "risk": risk.describe(),
                "risk_alpha": risk.alpha, "risk_weight": risk.weight, "time_quantile": time_quantile,
                "generations": generations, "popsize": popsize, "search": "CMA-ES (cma)"}
    with report.results_folder(out) as tmp:
        plan, rows, study = robust_front.verify(p, points, dist, tmp / "verification", n=verify_n, seed=seed,
                                                evaluations=verify_evaluations,
                                                workers=None if scheduler else workers,
                                                scheduler=scheduler, compiled=compiled, progress=progress)
        figures = robust_front.verification_figures(points, plan, rows, study)
        data = robust_front.write(p, points, plan, figures, settings, tmp, rows)
    return RobustFront(p, points, out, data)
