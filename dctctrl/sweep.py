"""Sweeps: a grid of engagements run in parallel, streamed to one CSV table, resumable.

A grid is the product of line-pressure profiles (constant pressures,
``--pressure``, and any profile files, ``--profile``), chamfer alignments, model
variants and any number of swept parameters (``--param section.field=v1,v2``) of
one parameter file. Every grid point is a :class:`Case` with a stable
:attr:`Case.case_id` (a hash of everything that changes its result: the parameter
file's text, the overrides, variant, profile, chamfer and solver tolerances).

Case ids are versioned so that old result tables stay resumable:

* a constant-pressure case (``--pressure``, or a profile file of kind
  ``constant``) keeps the original, unversioned id
  ``<variant><chamfer><p in MPa>MPa-<hash>`` with the hash over
  ``[model sha, variant, repr(p), chamfer, overrides, repr(rtol), repr(atol)]``;
* any other profile has the id ``<variant><chamfer><kind>-v2-<hash>`` with the
  hash over ``["v2", model sha, variant, profile, chamfer, overrides, repr(rtol),
  repr(atol)]``, where ``profile`` is the profile's canonical dict
  (:func:`profile_key`: :meth:`~dctctrl.profiles.Profile.to_dict` as sorted,
  compact JSON). The file's name and path are not part of it: the same profile
  under another name is the same case.

Both keys end with the methods where they are not the ones the ids predate:
``|engaged=<method>`` for an engaged stage other than CVODES, and ``|loop=sundials``
for compiled stage functions on the SUNDIALS loop (:func:`dctctrl.integrators.stage_loop`),
so that a resumed table never mixes the results of two methods.

:func:`run_case` is the worker: a top-level, picklable function that runs one
case and returns one flat row; a failing case becomes a row whose ``status`` is
the error message, never an exception. Workers keep the last few
:class:`~dctctrl.simulate.Simulator` objects, one per model, variant, tolerances
and profile shape (:attr:`~dctctrl.profiles.Profile.n_segments`), so the chamfer
alignments, pressures and same-shape profiles of one setting share one build
when they land on the same process; a simulator is reused only for a profile it
:meth:`~dctctrl.simulate.Simulator.accepts`.

:func:`run_sweep` executes the cases on a local
:class:`concurrent.futures.ProcessPoolExecutor` (default) or on an existing Dask
distributed cluster (``scheduler="tcp://host:port"``). Each row is appended to
``sweep.csv`` in the results folder and flushed to disk as soon as its run
finishes, so an interrupt (Ctrl-C) or a killed worker loses no finished run; a
new sweep over the same folder skips the cases that are already there with
status ``ok``. ``summary.json``, ``sweep.png`` and ``report.md`` are written when
the sweep completes.
"""

from __future__ import annotations

import csv
import hashlib
import itertools
import json
import math
import os
import signal
import socket
import sys
import threading
import time
import tomllib
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dctctrl import params as params_mod
from dctctrl import profiles
from dctctrl.errors import InputError
from dctctrl.outdir import check_target, mark
from dctctrl.powertrain import VARIANTS, propshaft_bodies

SWEEP_CSV = "sweep.csv"
SUMMARY_FILES = ("summary.json", "sweep.png", "report.md")
#: How long to wait for a Dask scheduler (and for its first worker) [s].
CONNECT_TIMEOUT_S = 10.0
#: Simulators kept per worker process (one per model variant, tolerances and profile shape of a study).
CACHE_SIZE = 12
DEFAULT_PRESSURE = "1MPa:10MPa:10"
#: Version tag of the case ids of non-constant profiles (constant pressures keep the unversioned id).
PROFILE_ID_VERSION = "v2"
DEFAULT_CHAMFER = "+,-"
DEFAULT_VARIANT = ",".join(VARIANTS)
#: Result columns after the case fields; ``clonk_<body>_rad_s`` columns are inserted per propshaft element.
META_COLUMNS = ["wall_s", "cpu_s", "worker", "status"]


class SweepStopped(Exception):
    """The sweep stopped early (interrupt, dead worker); finished runs are in the CSV.

    ``str(exc)`` is the one line to print; ``exit_code`` is 130 for an interrupt, 3 for a dead worker.
    """

    def __init__(self, message: str, exit_code: int, kept: int, total: int):
        super().__init__(message)
        self.exit_code, self.kept, self.total = exit_code, kept, total


# ----------------------------------------------------------------------------- grid


def profile_key(profile: profiles.Profile) -> str:
    """The canonical text of a profile: :meth:`~dctctrl.profiles.Profile.to_dict` as sorted, compact JSON.

    Floats are written by ``repr`` (exactly); the file a profile came from is not part of it.
    """
    return json.dumps(profile.to_dict(), sort_keys=True, separators=(",", ":"))


def profile_sha(profile: profiles.Profile) -> str:
    """First 12 hex digits of the SHA-256 of :func:`profile_key`."""
    return hashlib.sha256(profile_key(profile).encode()).hexdigest()[:12]


@dataclass(frozen=True)
class Case:
    """One grid point: a parameter file (by content), overrides, variant, profile, chamfer, tolerances.

    ``profile`` is None for a constant line pressure ``pressure_pa`` [Pa]; otherwise
    the case runs that (non-constant) profile and ``pressure_pa`` is its highest
    pressure, for the tables and plots only. ``profile_name`` is what the user
    called it (a name in ``controllers/`` or a file); it does not change the result.
    """

    model: str
    source: str
    model_sha: str
    variant: str
    pressure_pa: float
    chamfer: str
    overrides: tuple = ()
    rtol: float = 1e-8
    atol: float = 1e-10
    model_toml: str = field(default="", repr=False, compare=False)
    #: compiled stage functions; the same results to the bit on CasADi's CVODES, so not in the id unless
    #: they also select the SUNDIALS loop (:func:`dctctrl.integrators.stage_loop`)
    compiled: bool = field(default=False, compare=False)
    profile: profiles.Profile | None = None
    profile_name: str = field(default="", compare=False)
    #: how the engaged stage is integrated (:attr:`dctctrl.simulate.Options.engaged`, whose default this is)
    engaged: str = "exact"

    @property
    def case_id(self) -> str:
        """Stable id; the scheme (module docstring) is part of the resume contract."""
        overrides = [[n, repr(float(v))] for n, v in self.overrides]
        if self.profile is None:  # constant pressure: the original, unversioned id
            key = json.dumps([self.model_sha, self.variant, repr(float(self.pressure_pa)), self.chamfer,
                              overrides, repr(self.rtol), repr(self.atol)])
            digest = hashlib.sha256((key + self._methods_key).encode()).hexdigest()[:10]
            return f"{self.variant}{self.chamfer}{self.pressure_pa / 1e6:g}MPa-{digest}"
        key = json.dumps([PROFILE_ID_VERSION, self.model_sha, self.variant, profile_key(self.profile), self.chamfer,
                          overrides, repr(self.rtol), repr(self.atol)]) + self._methods_key
        digest = hashlib.sha256(key.encode()).hexdigest()[:10]
        return f"{self.variant}{self.chamfer}{self.profile.kind}-{PROFILE_ID_VERSION}-{digest}"

    @property
    def _methods_key(self) -> str:
        """The methods in the id: the engaged stage's, empty for the CVODES one, and the stage loop's,
        empty for CasADi's CVODES (the ids of both predate the choice)."""
        from dctctrl.integrators import stage_loop

        loop = stage_loop(self.compiled)
        return ("" if self.engaged == "cvodes" else f"|engaged={self.engaged}") + (
            "" if loop == "casadi" else f"|loop={loop}")

    @property
    def run_profile(self) -> profiles.Profile:
        """The line-pressure profile this case runs."""
        return profiles.constant(self.pressure_pa) if self.profile is None else self.profile

    @property
    def sim_key(self) -> tuple:
        """One engagement setting but for the chamfer: the groups of the run order."""
        return (self.model_sha, self.overrides, self.variant, float(self.pressure_pa), self.rtol, self.atol,
                "" if self.profile is None else profile_key(self.profile), self.engaged)

    @property
    def build_key(self) -> tuple:
        """What the stage functions are built for: a :class:`~dctctrl.simulate.Simulator` runs any profile
        with as many segments (any pressure), and any parameter set of its structure (the overrides of
        fields in :data:`dctctrl.simulate.BUILT_IN` and of non-scalar fields are part of the key)."""
        from dctctrl.simulate import BUILT_IN

        structural = tuple((n, v) for n, v in self.overrides if n in BUILT_IN or n not in params_mod.SCALAR_NAMES)
        return (self.model_sha, structural, self.variant, self.rtol, self.atol, self.compiled, self.engaged,
                self.run_profile.n_segments)

    def fields(self) -> dict:
        """The case columns of its row (``profile`` and ``profile_sha`` only for a non-constant profile)."""
        out = {"case_id": self.case_id, "model": self.model, "variant": self.variant,
               "pressure_pa": float(self.pressure_pa)}
        if self.profile is not None:
            out.update(profile=self.profile_name, profile_sha=profile_sha(self.profile))
        return {**out, "chamfer": self.chamfer, **{n: float(v) for n, v in self.overrides}, "rtol": self.rtol,
                "atol": self.atol}


@dataclass
class Grid:
    """The product of profiles x chamfers x variants x swept parameters of one parameter file.

    The profiles are the constant ``pressures`` [Pa] and the non-constant
    ``profiles``, a list of ``(name, Profile)``. With any of the latter the table
    has the columns ``profile`` (the name, empty for a constant pressure) and
    ``profile_sha`` (:func:`profile_sha`) after ``pressure_pa``.
    """

    model: str
    source: str
    model_sha: str
    model_toml: str
    bodies: list
    pressures: list
    chamfers: list
    variants: list
    sweep_params: dict
    rtol: float
    atol: float
    compiled: bool = False
    profiles: list = field(default_factory=list)

    def combos(self) -> list[tuple]:
        """Every combination of the swept parameters as ``((name, value), ...)``."""
        names = list(self.sweep_params)
        return [tuple(zip(names, vals)) for vals in itertools.product(*self.sweep_params.values())]

    def cases(self) -> list[Case]:
        points = [(p, None, "") for p in self.pressures] + [(prof.max_pressure(), prof, name)
                                                             for name, prof in self.profiles]
        return [Case(self.model, self.source, self.model_sha, v, p, c, combo, self.rtol, self.atol, self.model_toml,
                     self.compiled, prof, name)
                for v in self.variants for combo in self.combos() for p, prof, name in points for c in self.chamfers]

    def header(self) -> list[str]:
        clonk = [f"clonk_{b}_rad_s" for b in self.bodies]
        profile = ["profile", "profile_sha"] if self.profiles else []
        return (["case_id", "model", "variant", "pressure_pa", *profile, "chamfer", *self.sweep_params, "rtol",
                 "atol", "engagement_time_s", *clonk, "clonk_max_rad_s", "lockup_impulse_nms", "second_bump_ratio",
                 *META_COLUMNS])

    def describe(self) -> dict:
        out = {"pressures_pa": self.pressures, "chamfers": self.chamfers, "variants": self.variants,
               "params": self.sweep_params, "rtol": self.rtol, "atol": self.atol}
        if self.profiles:
            out["profiles"] = [{"name": name, "source": prof.source, "sha": profile_sha(prof),
                                "profile": prof.to_dict()} for name, prof in self.profiles]
        return out


def _clean(x: float) -> float:
    """Round to 12 significant digits so that '2.5MPa' and a linspace point give one case id."""
    return float(f"{x:.12g}") + 0.0


def split_list(text: str, option: str) -> list[str]:
    items = [s.strip() for s in str(text).split(",")]
    if not items or any(not s for s in items):
        raise InputError(f"{option}: empty item in {text!r}; write a comma-separated list")
    if len(set(items)) != len(items):
        raise InputError(f"{option}: repeated value in {text!r}")
    return items


def _range_or_list(text: str, option: str, read) -> list[float]:
    """``lo:hi:n`` (n points, ends included) or ``a,b,c``; ``read(item)`` turns an item into a float."""
    text = str(text).strip()
    if ":" in text:
        parts = [s.strip() for s in text.split(":")]
        if len(parts) != 3:
            raise InputError(f"{option}: cannot read range {text!r}; write LO:HI:N (N points, ends included)")
        lo, hi = read(parts[0]), read(parts[1])
        try:
            n = int(parts[2])
        except ValueError:
            raise InputError(f"{option}: the point count {parts[2]!r} in {text!r} is not an integer") from None
        if n < 2:
            raise InputError(f"{option}: a range needs at least 2 points, got {n} in {text!r}")
        if not hi > lo:
            raise InputError(f"{option}: the range {text!r} must go from low to high")
        values = [_clean(v) for v in np.linspace(lo, hi, n)]
    else:
        values = [_clean(read(s)) for s in split_list(text, option)]
    if len(set(values)) != len(values):
        raise InputError(f"{option}: repeated value in {text!r}")
    return values


def parse_pressures(text: str, option: str = "--pressure") -> list[float]:
    """``"1MPa:10MPa:10"`` (10 points, ends included) or ``"1MPa,2.5MPa"`` -> pressures [Pa], each > 0."""
    if not str(text).strip():
        raise InputError(f"{option}: empty; give LO:HI:N (N points, ends included) or a list such as 1MPa,2.5MPa")

    def read(item):
        p = profiles.parse_pressure(item, option)
        if p <= 0:
            raise InputError(f"{option}: pressure {item!r} must be positive for an engagement")
        return p

    return _range_or_list(text, option, read)


def parse_profiles(text: str, option: str = "--profile") -> list[tuple[str, profiles.Profile]]:
    """``"two_level,ramp"`` (names in ``controllers/`` or TOML files) -> ``[(name, Profile), ...]``.

    Raises
    ------
    InputError
        One line: an empty list or item, a bad profile file (naming the file and
        the field), a profile that never rises above 0 Pa, or the same profile
        twice (by content, under any name).
    """
    if not str(text).strip():
        raise InputError(f"{option}: empty; give profile names in controllers/ or TOML files, e.g. two_level,ramp")
    out: list[tuple[str, profiles.Profile]] = []
    for name in split_list(text, option):
        prof = profiles.load_profile(profiles.resolve_profile(name))
        if prof.max_pressure() <= 0:
            raise InputError(f"{prof.source}: the profile never rises above 0 Pa; an engagement needs a pressure")
        twin = next((n for n, q in out if q == prof), None)
        if twin is not None:
            raise InputError(f"{option}: {name!r} is the same profile as {twin!r} (repeated value in {text!r})")
        out.append((name, prof))
    return out


def parse_chamfers(text: str, option: str = "--chamfer") -> list[str]:
    """``"+,-"`` -> ``["+", "-"]``."""
    items = split_list(text, option)
    for s in items:
        if s not in ("+", "-"):
            raise InputError(f"{option}: chamfer alignment must be + or -, got {s!r}")
    return items


def parse_variants(text: str, option: str = "--variant") -> list[str]:
    """``"no-backlash,backlash"`` -> a list of model variants."""
    items = split_list(text, option)
    for s in items:
        if s not in VARIANTS:
            raise InputError(f"{option}: unknown variant {s!r} (known: {', '.join(VARIANTS)})")
    return items


def parse_param(text: str, p: params_mod.PowertrainParams, option: str = "--param") -> tuple[str, list[float]]:
    """``"section.field=v1,v2"`` or ``"section.field=lo:hi:n"`` -> ``(name, values)``, checked against ``p``."""
    name, eq, values = str(text).partition("=")
    name = name.strip()
    if not eq or not name or not values.strip():
        raise InputError(f"{option} {text!r}: write section.field=v1,v2,... or section.field=lo:hi:n")
    known = params_mod.flat(p)
    if name not in known:
        section = name.partition(".")[0]
        same = [n for n in known if n.startswith(section + ".")]
        hint = (f"known in [{section}]: {', '.join(n.partition('.')[2] for n in same)}" if same
                else f"known sections: {', '.join(params_mod.SECTIONS)}")
        raise InputError(f"{option} {name}: unknown parameter '{name}' in {p.source} ({hint})")

    def read(item):
        try:
            v = float(item)
        except ValueError:
            raise InputError(f"{option} {name}: {item!r} is not a number") from None
        if not math.isfinite(v):
            raise InputError(f"{option} {name}: {item!r} is not finite")
        return v

    vals = _range_or_list(values, f"{option} {name}", read)
    for v in vals:
        try:
            params_mod.replace(p, {name: v})
        except InputError as exc:
            raise InputError(f"{option} {name}={v:g}: {exc}") from None
    return name, vals


def make_grid(model: str | Path | None = None, pressure: str | None = None, chamfer: str = DEFAULT_CHAMFER,
              variant: str = DEFAULT_VARIANT, param: list[str] | tuple = (), rtol: float = 1e-8,
              atol: float = 1e-10, compiled: bool = False, profile: str | None = None) -> Grid:
    """Validate a sweep specification against the parameter file; raises :class:`InputError` (one line).

    ``pressure`` (:func:`parse_pressures`) and ``profile`` (:func:`parse_profiles`)
    together give the profiles of the grid; with neither, ``pressure`` is
    :data:`DEFAULT_PRESSURE`. A profile file of kind ``constant`` is a constant
    pressure like those of ``pressure`` (the same case id); giving one pressure
    both ways is a repeated value.
    """
    if pressure is None and profile is None:
        pressure = DEFAULT_PRESSURE
    path = params_mod.resolve_model(model)
    p = params_mod.load(path)
    text = Path(path).read_text(encoding="utf-8")
    sweep_params = {}
    for item in param:
        name, vals = parse_param(item, p)
        if name in sweep_params:
            raise InputError(f"--param {name}: given twice; put all its values in one --param")
        sweep_params[name] = vals
    pressures = [] if pressure is None else parse_pressures(pressure)
    shaped = []
    for name, prof in ([] if profile is None else parse_profiles(profile)):
        if prof.kind != "constant":
            shaped.append((name, prof))
            continue
        value = _clean(prof.p)  # a constant pressure, as if given to --pressure
        if value in pressures:
            raise InputError(f"--profile: {name!r} is the constant {value / 1e6:g} MPa, already in --pressure "
                             "(repeated value)")
        pressures.append(value)
    chamfers = parse_chamfers(chamfer)
    variants = parse_variants(variant)
    grid = Grid(p.name, p.source, hashlib.sha256(text.encode()).hexdigest()[:16], text, propshaft_bodies(p),
                pressures, chamfers, variants, sweep_params, float(rtol), float(atol), bool(compiled), shaped)
    for combo in grid.combos():
        q, shown = p, ", ".join(f"{n}={v:g}" for n, v in combo)
        if combo:
            try:
                q = params_mod.replace(p, dict(combo))
            except InputError as exc:
                raise InputError(f"--param {shown}: {exc}") from None
        if pressures and max(pressures) > q.actuator.p_max:
            raise InputError(f"--pressure: {max(pressures) / 1e6:g} MPa exceeds actuator.p_max = "
                             f"{q.actuator.p_max / 1e6:g} MPa of {p.source}" + (f" (with {shown})" if combo else ""))
        for _, prof in shaped:
            try:
                profiles.check_limit(prof, q.actuator.p_max, f"{prof.source} (actuator.p_max of {p.source})")
            except InputError as exc:
                raise InputError(f"--param {shown}: {exc}" if combo else str(exc)) from None
    return grid


# ----------------------------------------------------------------------------- worker

_SIMULATORS: OrderedDict = OrderedDict()
_PARAMS: OrderedDict = OrderedDict()


def _params(model_sha: str, overrides: tuple, model_toml: str, model: str, source: str):
    """The parameter set of a model text with ``overrides``, validated once per process (a few kept)."""
    pkey = (model_sha, overrides)
    if pkey not in _PARAMS:
        if len(_PARAMS) >= 4 * CACHE_SIZE:
            _PARAMS.pop(next(iter(_PARAMS)))
        base = (model_sha, ())
        if base not in _PARAMS:
            _PARAMS[base] = params_mod.from_dict(tomllib.loads(model_toml), name=model, source=source)
        _PARAMS[pkey] = params_mod.replace(_PARAMS[base], dict(overrides)) if overrides else _PARAMS[base]
    return _PARAMS[pkey]


def params_for(case: Case):
    """The parameter set ``case`` runs: its model with its overrides."""
    return _params(case.model_sha, case.overrides, case.model_toml, case.model, case.source)


def simulator_for(case: Case):
    """A simulator for ``case``: the cached one of its :attr:`Case.build_key` if it accepts the case's profile.

    It may have been built for another parameter set of the same structure; run it with
    ``params=params_for(case)`` (:func:`run_case` does).
    """
    from dctctrl.simulate import Options, Simulator, kept

    prof = case.run_profile
    return kept(_SIMULATORS, case.build_key, CACHE_SIZE, lambda: Simulator(
        params_for(case), prof, case.variant,
        Options(rtol=case.rtol, atol=case.atol, compiled=case.compiled, engaged=case.engaged)),
        lambda sim: sim.accepts(prof))


def failure_message(exc: BaseException) -> str:
    from dctctrl.errors import SolverError

    text = (str(exc).strip().splitlines() or [""])[0]
    if isinstance(exc, SolverError):
        return f"solver error: {text}"
    if isinstance(exc, InputError):
        return f"input error: {text}"
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def result_columns(res) -> dict:
    """The result columns of a row from a :class:`~dctctrl.simulate.Result` (:func:`dctctrl.measures.engagement_measures`).

    A measure that does not exist for the run is ``None``, written as an empty
    cell: the second-bump ratio when the blocking or dog-indexing stage took no
    time (:func:`dctctrl.measures.second_bump_ratio`).
    """
    m = res.measures()
    out = {"engagement_time_s": m.engagement_time_s}
    for b, v in zip(res.propshaft, m.clonk.elements_rad_s):
        out[f"clonk_{b}_rad_s"] = float(v)
    out.update(clonk_max_rad_s=m.clonk_max_rad_s, lockup_impulse_nms=m.lockup_impulse_nms,
               second_bump_ratio=m.second_bump_ratio)
    return out


def cpu_time() -> float:
    """This process's CPU time and that of its finished children [s].

    A worker's first run of a simulator may compile its stage functions: the C
    compiler is a child process, whose time :func:`time.process_time` leaves out.
    """
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run_case(case: Case) -> dict:
    """Run one engagement; returns the flat row (``status`` "ok" or the error message). Never raises."""
    t0, c0 = time.perf_counter(), cpu_time()
    row = case.fields()
    try:
        res = simulator_for(case).run(+1 if case.chamfer == "+" else -1, profile=case.run_profile,
                                      params=params_for(case))
        row.update(result_columns(res), status="ok")
    except Exception as exc:  # a failing case is a row, not the end of the sweep
        row["status"] = failure_message(exc)
    row.update(wall_s=time.perf_counter() - t0, cpu_s=cpu_time() - c0,
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


def _worker_init() -> None:
    """Local pool workers: the parent handles Ctrl-C; anything printed goes to stderr, never into --json."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        sys.stdout.flush()
        os.dup2(2, 1)
    except OSError:  # pragma: no cover - no usable stderr
        pass


# ----------------------------------------------------------------------------- engines


class _Engine:
    """``with engine:`` closes the engine at the end, or aborts it on an exception (Ctrl-C, SIGTERM):
    what is queued is dropped, not waited for."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, _exc, _tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


class LocalEngine(_Engine):
    """A process pool on this machine."""

    kind = "local"

    def __init__(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import forkserver

        self.workers = workers
        self.address = None
        # forkserver, not fork: the parent holds CasADi and the progress-bar thread, which fork would copy
        # mid-state. The server (started once per parent process) imports the simulator; each worker is a
        # cheap fork of it, and the command line's own imports are not repeated in every worker.
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["dctctrl.sweep", "dctctrl.simulate"]
                                   + [m for m in ("dctctrl.cli", "dctctrl.compare") if m in sys.modules])
        # started with SIGINT ignored, the server and every worker forked from it ignore a terminal's Ctrl-C
        # from their first instruction: the parent handles it (this only blocks for the fork and exec)
        main = threading.current_thread() is threading.main_thread()
        old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
        try:
            forkserver.ensure_running()
        finally:
            if main:
                signal.signal(signal.SIGINT, old)
        self.ex = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_worker_init)

    def submit(self, case, fn=None):
        """Run ``fn(case)`` (default :func:`run_case`) on a worker; returns its future."""
        return self.ex.submit(run_case if fn is None else fn, case)

    def as_completed(self, futures):
        from concurrent.futures import as_completed

        return as_completed(futures)

    def result(self, fut):
        from concurrent.futures.process import BrokenProcessPool

        try:
            return fut.result()
        except BrokenProcessPool:
            raise WorkerDied("a worker process died (killed or crashed)") from None

    def abort(self):
        """Cancel what has not started and stop the workers now (their unfinished runs are lost anyway)."""
        procs = list((getattr(self.ex, "_processes", None) or {}).values())  # before shutdown forgets them
        self.ex.shutdown(wait=False, cancel_futures=True)
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
        for proc in procs:
            proc.join(5)

    def close(self):
        self.ex.shutdown(wait=True)


class _DaskEngine(_Engine):
    """An existing Dask distributed cluster, reached through its scheduler."""

    kind = "dask"

    def __init__(self, address: str):
        try:
            from dask.distributed import Client
        except ImportError:
            raise InputError("--scheduler needs Dask distributed: pip install 'dctctrl[dask]'") from None
        try:
            self.client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            text = (str(exc).splitlines() or [""])[0] or type(exc).__name__
            raise InputError(f"--scheduler {address}: cannot reach the Dask scheduler ({text})") from None
        try:
            self.client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError):
            self.client.close()
            raise InputError(f"--scheduler {address}: the Dask cluster has no workers "
                             f"(none joined within {CONNECT_TIMEOUT_S:g} s)") from None
        self.address = address
        self.workers = int(sum(self.client.nthreads().values()))

    def submit(self, case):
        return self.client.submit(run_case, case, pure=False)

    def as_completed(self, futures):
        from dask.distributed import as_completed

        return as_completed(futures, loop=self.client.loop)

    def result(self, fut):
        return fut.result()

    def abort(self):
        self.close()

    def close(self):
        try:
            self.client.close()
        except Exception:  # noqa: BLE001 - closing a lost connection
            pass


class WorkerDied(Exception):
    pass


def _order(cases: list[Case], workers: int) -> list[Case]:
    """Longest first (backlash, low pressure), the chamfers of one Simulator close together.

    Groups are taken ``workers`` at a time and their chamfers interleaved
    (a+, b+, a-, b-): a worker that finishes ``a+`` first picks up ``a-`` and
    reuses its Simulator.
    """
    groups: OrderedDict = OrderedDict()
    for c in cases:
        groups.setdefault(c.sim_key, []).append(c)
    keys = sorted(groups, key=lambda k: (k[2] != "backlash", k[3]))
    ordered = []
    for i in range(0, len(keys), max(workers, 1)):
        block = [groups[k] for k in keys[i:i + max(workers, 1)]]
        for j in range(max(len(g) for g in block)):
            ordered += [g[j] for g in block if j < len(g)]
    return ordered


# ----------------------------------------------------------------------------- table


@contextmanager
def _hold_signals():
    """Defer Ctrl-C and SIGTERM until a row is completely on disk, then deliver them to their own handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught = []
    old = {s: signal.signal(s, lambda signum, _frame: caught.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    for s in dict.fromkeys(caught):
        if old[s] is not signal.SIG_IGN:
            signal.raise_signal(s)


def _fsync_write(path: Path, header: list[str], rows: list[dict]) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, header, restval="", extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def atomic_write(path: Path, write) -> None:
    """``write(tmp)`` to a hidden sibling of ``path`` with its suffix (which picks a figure's format), then rename it
    into place: a reader sees the old file or the new one, never a half-written one."""
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    write(tmp)
    os.replace(tmp, path)


def read_rows(path: Path) -> tuple[list[str], list[dict]]:
    """The header and the complete rows of a sweep CSV (a torn last line, cut by a crash, is dropped)."""
    path = Path(path)
    if not path.exists():
        return [], []
    text = path.read_text(encoding="utf-8", errors="replace")
    if not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
    reader = csv.reader(text.splitlines())
    header = next(reader, [])
    rows = [dict(zip(header, r)) for r in reader if len(r) == len(header)]
    return header, [r for r in rows if r.get("status") and r.get("case_id")]


class _Table:
    """``sweep.csv``: existing rows are kept; every new row is appended and fsynced."""

    def __init__(self, path: Path, header: list[str], grid_ids: set):
        self.path = path
        old_header, old_rows = read_rows(path)
        # keep every row of other grids and the first ok row of each case of this one; failed rows of this
        # grid are dropped (they are run again), and so is a line torn by a crash
        keep, seen = [], set()
        for r in old_rows:
            cid = r["case_id"]
            if cid in grid_ids:
                if r["status"] != "ok" or cid in seen:
                    continue
                seen.add(cid)
            keep.append(r)
        self.done = {r["case_id"]: r for r in keep if r["case_id"] in grid_ids}
        self.header = header + [c for c in old_header if c not in header]
        raw = path.read_bytes() if path.exists() else b""
        clean = (old_header == self.header and raw.endswith(b"\n") and len(keep) == len(old_rows)
                 and raw.count(b"\n") == len(old_rows) + 1)
        if not clean:  # rewrite once, atomically; from here on rows are only appended
            _fsync_write(path, self.header, keep)
        self.fh = open(path, "a", newline="")
        self.writer = csv.DictWriter(self.fh, self.header, restval="", extrasaction="ignore", lineterminator="\n")

    def append(self, row: dict) -> None:
        with _hold_signals():
            self.writer.writerow(row)
            self.fh.flush()
            os.fsync(self.fh.fileno())

    def close(self):
        self.fh.close()


# ----------------------------------------------------------------------------- running


def run_sweep(grid: Grid, out: str | Path, workers: int | None = None, scheduler: str | None = None,
              progress: bool | None = None) -> dict:
    """Run every case of ``grid`` not yet in ``out/sweep.csv``; returns the summary (also ``summary.json``).

    Parameters
    ----------
    grid : from :func:`make_grid`.
    out : the results folder; created if missing, and resumed if it holds a ``sweep.csv``. It must be absent,
        empty or a folder dctctrl wrote (with :data:`dctctrl.outdir.MARKER`, written when a sweep starts).
    workers : local worker processes (default 2); not with ``scheduler``.
    scheduler : a Dask scheduler address (``tcp://host:port``): run on that cluster instead.
    progress : show a tqdm progress bar on stderr (default: when stderr is a terminal).

    Raises
    ------
    InputError
        Bad ``workers``/``scheduler``, Dask missing, the scheduler unreachable, or ``out`` holds files
        dctctrl did not write (before anything is written).
    SweepStopped
        Ctrl-C (``exit_code`` 130) or a dead local worker (3); the finished rows are in ``sweep.csv``.
    """
    return run_cases(grid.cases(), grid.header(), out, lambda *a: _finish(grid, *a), workers, scheduler, progress)


def make_engine(workers: int, scheduler: str | None = None):
    """A pool of ``workers`` local processes, or the Dask cluster whose scheduler is at ``scheduler``."""
    return _DaskEngine(scheduler) if scheduler else LocalEngine(workers)


def run_cases(cases: list[Case], header: list[str], out: str | Path, finish, workers: int | None = None,
              scheduler: str | None = None, progress: bool | None = None, desc: str = "sweep",
              table_name: str = SWEEP_CSV, summary_files: tuple = SUMMARY_FILES, order=None) -> dict:
    """The engine of :func:`run_sweep` for any list of cases (a sweep's grid, a spread's sample).

    Runs every case not yet in ``out/<table_name>`` (columns ``header``), streaming rows as
    they finish; ``finish(out, table_path, ids, resumed, new_rows, wall, engine)`` writes the
    summary files once all are done and returns the summary; ``order(cases, workers)`` is the
    order they are submitted in (default :func:`_order`). Arguments and exceptions as
    :func:`run_sweep`.
    """
    if scheduler is not None and workers is not None:
        raise InputError("--workers sets the local pool; a Dask cluster (--scheduler) brings its own workers")
    workers = 2 if workers is None else int(workers)
    if workers < 1:
        raise InputError(f"--workers must be a positive integer, got {workers}")
    out = Path(out)
    check_target(out)
    table_path = out / table_name
    if table_path.exists():
        old = read_rows(table_path)[0]
        if old and ("case_id" not in old or "status" not in old):
            raise InputError(f"{table_path}: not a dctctrl sweep table (no case_id/status columns)")
    ids = {c.case_id for c in cases}
    todo_count = len(ids - _done_ids(table_path, ids))
    engine = None
    if todo_count:  # connect first: an unreachable scheduler is bad input, reported before anything is written
        engine = make_engine(min(workers, todo_count), scheduler)
    try:
        return _execute(cases, header, finish, ids, out, table_path, engine, progress, desc, summary_files,
                        order or _order)
    except KeyboardInterrupt:  # outside the run loop: while preparing the table or writing the summary
        kept = len(_done_ids(table_path, ids))
        raise SweepStopped(f"interrupted: {kept} of {len(cases)} runs are kept in {table_path}; "
                           "run the same command again to resume", 130, kept, len(cases)) from None
    finally:
        if engine is not None:
            engine.abort()


def _execute(cases, header, finish, ids, out, table_path, engine, progress, desc, summary_files, order) -> dict:
    from tqdm import tqdm

    total = len(cases)
    out.mkdir(parents=True, exist_ok=True)
    mark(out)
    table = _Table(table_path, header, ids)
    resumed = set(table.done)
    todo = [c for c in cases if c.case_id not in resumed]
    if todo:
        for name in summary_files:  # stale until this sweep completes
            (out / name).unlink(missing_ok=True)
    new_rows: list[dict] = []
    failed = 0
    t_start = time.perf_counter()
    bar = tqdm(total=total, initial=len(resumed), unit="run", desc=desc, file=sys.stderr,
               disable=(None if progress is None else not progress), dynamic_ncols=True)
    try:
        if todo:
            with _hold_signals():  # the first submits start the workers: let them start before stopping them
                futures = {engine.submit(c): c for c in order(todo, engine.workers)}
            for fut in engine.as_completed(list(futures)):
                case = futures[fut]
                try:
                    row = engine.result(fut)
                except WorkerDied:
                    raise
                except Exception as exc:  # noqa: BLE001 - e.g. Dask KilledWorker: the case failed, the sweep goes on
                    row = {**case.fields(), "status": failure_message(exc), "worker": ""}
                table.append(row)
                new_rows.append(row)
                failed += row["status"] != "ok"
                bar.update(1)
                bar.set_postfix(failed=failed, refresh=False)
    except (KeyboardInterrupt, WorkerDied) as exc:
        bar.close()
        table.close()
        engine.abort()
        # counted on disk, not in new_rows: the interrupt may land between a row's write and its bookkeeping
        kept = len(_done_ids(table_path, ids))
        where = f"{kept} of {total} runs are kept in {table_path}; run the same command again to resume"
        if isinstance(exc, KeyboardInterrupt):
            raise SweepStopped(f"interrupted: {where}", 130, kept, total) from None
        raise SweepStopped(f"sweep stopped: {exc}; {where}", 3, kept, total) from None
    wall = time.perf_counter() - t_start
    bar.close()
    table.close()
    if engine is not None:
        engine.close()
    return finish(out, table_path, ids, resumed, new_rows, wall, engine)


def _done_ids(table_path: Path, ids: set) -> set:
    return {r["case_id"] for r in read_rows(table_path)[1] if r.get("status") == "ok" and r.get("case_id") in ids}


def number(v) -> float:
    """A table cell as a float; nan for an empty or non-numeric cell."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def run_stats(new_rows: list, wall: float, engine) -> dict:
    """The engine and the work of the runs just computed: ``engine``, ``scheduler``, ``workers``, ``cpu_s``
    (summed over the workers) and ``worker_stats`` (runs, busy and CPU time per worker) [s]."""
    stats = {}
    for r in new_rows:
        s = stats.setdefault(r.get("worker") or "?", {"runs": 0, "busy_s": 0.0, "cpu_s": 0.0})
        s["runs"] += 1
        s["busy_s"] += 0.0 if math.isnan(number(r.get("wall_s"))) else number(r["wall_s"])
        s["cpu_s"] += 0.0 if math.isnan(number(r.get("cpu_s"))) else number(r["cpu_s"])
    return {"engine": engine.kind if engine is not None else None,
            "scheduler": engine.address if engine is not None else None,
            "workers": engine.workers if engine is not None else 0,
            "cpu_s": sum(s["cpu_s"] for s in stats.values()),
            "worker_stats": [{"worker": w, **s, "busy_fraction": s["busy_s"] / wall if wall > 0 else None,
                              "cpu_fraction": s["cpu_s"] / wall if wall > 0 else None}
                             for w, s in sorted(stats.items())]}


def _finish(grid: Grid, out: Path, table_path: Path, ids: set, resumed: set, new_rows: list, wall: float,
            engine) -> dict:
    rows = {}
    for r in read_rows(table_path)[1]:  # the latest row of each grid case
        if r.get("case_id") in ids:
            rows[r["case_id"]] = r
    order = [c.case_id for c in grid.cases()]
    rows = [rows[i] for i in order if i in rows]
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [{"case_id": r["case_id"], "status": r["status"]} for r in rows if r["status"] != "ok"]
    computed = len(new_rows)
    st = run_stats(new_rows, wall, engine)
    n_workers, cpu_total = st["workers"], st["cpu_s"]
    summary = {
        "model": grid.model, "source": grid.source, "grid": grid.describe(),
        "counts": {"total": len(order), "ok": len(ok), "failed": len(failed), "resumed": len(resumed),
                   "computed": computed},
        "wall_s": wall, "runs_per_second": computed / wall if computed and wall > 0 else None,
        "engine": st["engine"], "scheduler": st["scheduler"], "workers": n_workers, "cpu_s": cpu_total,
        "cpu_utilisation": cpu_total / (wall * n_workers) if computed and n_workers and wall > 0 else None,
        "worker_stats": st["worker_stats"], "failed": failed,
        "files": [SWEEP_CSV, *SUMMARY_FILES], "results_dir": str(out),
    }
    atomic_write(out / "sweep.png", lambda tmp: _plot(grid, ok, tmp))
    atomic_write(out / "report.md", lambda tmp: tmp.write_text(_report(grid, summary, rows)))
    atomic_write(out / "summary.json", lambda tmp: tmp.write_text(json.dumps(summary, indent=2) + "\n"))
    return summary


def _series(grid: Grid, rows: list[dict]) -> dict:
    """``{label: (pressures_mpa, engagement_ms, clonk_max)}``: one line per variant, chamfer and parameter set."""
    lines: OrderedDict = OrderedDict()
    for r in rows:
        label = f"{r['variant']}, chamfer {r['chamfer']}" + (f", {r['profile']}" if r.get("profile") else "") + "".join(
            f", {n}={number(r.get(n)):g}" for n in grid.sweep_params)
        lines.setdefault(label, []).append((number(r["pressure_pa"]) / 1e6, 1e3 * number(r["engagement_time_s"]),
                                            number(r["clonk_max_rad_s"])))
    return {k: tuple(np.array(v)[np.argsort(np.array(v)[:, 0])].T) for k, v in lines.items()}


def _plot(grid: Grid, ok: list[dict], path: Path) -> None:
    import matplotlib.pyplot as plt  # the backend is the caller's (the command line selects Agg)

    fig, axes = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for label, (p, t, c) in _series(grid, ok).items():
        style = "-o" if "no-backlash" in label else "--s"
        axes[0].plot(p, t, style, ms=4, label=label)
        axes[1].plot(p, c, style, ms=4, label=label)
    axes[0].set_ylabel("engagement time [ms]")
    axes[1].set_ylabel("clonk max (RMS 300-5000 Hz) [rad/s]")
    axes[1].set_xlabel("line pressure [MPa] (of a profile: its highest)" if grid.profiles else "line pressure [MPa]")
    axes[0].set_title(f"Sweep of {grid.model}: {len(ok)} engagements")
    for ax in axes:
        ax.grid(alpha=0.3)
    if ok:
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _report(grid: Grid, summary: dict, rows: list[dict]) -> str:
    from dctctrl.report import markdown_table

    c = summary["counts"]
    pnames = list(grid.sweep_params)
    shaped = ["profile"] if grid.profiles else []

    def bump(v):  # an empty cell: no second bump for this run
        return "" if v in ("", None) else f"{number(v):.3f}"

    table = [[r["variant"], r["chamfer"], f"{number(r['pressure_pa']) / 1e6:g}", *[r.get(c, "") for c in shaped],
              *[f"{number(r.get(n)):g}" for n in pnames],
              *(["", "", "", ""] if r["status"] != "ok" else
                [f"{1e3 * number(r['engagement_time_s']):.2f}", f"{number(r['clonk_max_rad_s']):.4g}",
                 f"{number(r['lockup_impulse_nms']):.4g}", bump(r.get("second_bump_ratio"))]),
              r["status"]] for r in rows]
    rps = summary["runs_per_second"]
    workers = markdown_table(["worker", "runs", "busy [s]", "CPU [s]", "busy / wall"],
                             [[w["worker"], w["runs"], f"{w['busy_s']:.1f}", f"{w['cpu_s']:.1f}",
                               f"{w['busy_fraction']:.2f}"] for w in summary["worker_stats"]])
    return (f"# Sweep: {grid.model}\n\nParameters: `{grid.source}`; solver rtol {grid.rtol:g}, atol {grid.atol:g}.\n\n"
            f"* runs: {c['total']} in the grid, {c['ok']} ok, {c['failed']} failed; {c['computed']} computed now, "
            f"{c['resumed']} resumed from an earlier run\n"
            f"* wall time {summary['wall_s']:.1f} s on {summary['workers']} {summary['engine'] or 'no'} workers"
            + (f", {rps:.3f} runs/s" if rps else "") + "\n\n"
            + (workers + "\n" if summary["worker_stats"] else "")
            + "![engagement time and clonk vs pressure](sweep.png)\n\n"
            + markdown_table(["variant", "chamfer", "p [MPa]", *shaped, *pnames, "engagement [ms]", "clonk max [rad/s]",
                              "lock-up impulse [N m s]", "second bump", "status"], table)
            + f"\nData: [{SWEEP_CSV}]({SWEEP_CSV}), [summary.json](summary.json)\n")
