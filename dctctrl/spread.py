"""Profiles judged over the production spread of the gearbox: a parameter distribution and a sample.

One nominal parameter set says little about a line-pressure profile: a few per cent
of cone friction, regulator gain or timing move the lock-up against the driveline's
ringing, and with it the clonk. This module measures a profile the way a calibration
engineer asks about it, over the gearboxes that are built:

* :class:`Distribution` -- a distribution file (``models/spread.toml``): entries that
  each draw one variable (uniform, truncated normal or discrete) and apply it to one
  or more model fields (scaled together, set, or added), or to the chamfer alignment.
  Loading checks every entry against the model it will be applied to: an unknown
  field, a range the model would reject, a missing source are one-line errors;
* :meth:`Distribution.sample` -- ``n`` members drawn with a seed. Member ``k`` has its
  own random stream (``SeedSequence(seed, spawn_key=(k,))``), so a smaller sample is
  a prefix of a larger one and a sample from ``first = n`` is disjoint from it;
  :meth:`Distribution.member_params` validates each drawn set like a model file and
  refuses one outside a field's range, never clipping it;
* :func:`make_plan` and :func:`run` -- every profile x evaluation x member as a case
  of the sweep's engine (local processes, or Dask), streamed to ``spread.csv`` and
  resumable;
* :func:`statistics` -- per profile and evaluation: the mean (with its standard
  error), median and 90th percentile of the clonk and the engagement time, and the
  share of members in which the profile is quieter than its baseline on the same
  member (by default the constant pressure of equal nominal engagement time).

The evaluations are those of ``dctctrl compare`` (:data:`EVALUATIONS`). With the
paper-calibrated contacts (``backlash``) the rattle is chaotic: a member's clonk is
one draw, and the sample mean with its standard error is the figure to quote.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dctctrl import params as params_mod
from dctctrl import profiles, report, studies, sweep
from dctctrl.errors import InputError
from dctctrl.profiles import Profile

#: The distribution shipped with the package.
DEFAULT_SPREAD = params_mod.MODELS_DIR / "spread.toml"
#: Size and seed of the default verification sample.
DEFAULT_N = 64
DEFAULT_SEED = 1
#: The evaluations of a profile, as in ``dctctrl compare``: name -> (model variant, overrides).
MODEL_VARIANTS = {
    "no-backlash": ("no-backlash", ()),
    "backlash": ("backlash", ()),
    # the contact dampings of models/reference_damped_contacts.toml (dctctrl.contacts)
    "backlash-damped": ("backlash", tuple(sorted(studies.DAMPED_CONTACTS.items()))),
}
EVALUATIONS = tuple(MODEL_VARIANTS)
DEFAULT_EVALUATIONS = ("no-backlash", "backlash-damped")
#: The run's chamfer alignment, which an entry may draw like a field.
CHAMFER = "chamfer"
MODES = ("scale", "set", "add")
DISTRIBUTIONS = ("uniform", "normal", "discrete")
#: Draws of a truncated normal before the entry is called empty.
MAX_REDRAWS = 10000
SPREAD_CSV = "spread.csv"
SUMMARY_FILES = ("summary.json", "members.csv", "spread.png", "report.md")


# ----------------------------------------------------------------------------- distribution


@dataclass(frozen=True)
class Entry:
    """One variable of the spread and the fields it moves.

    Attributes
    ----------
    name : str
    fields : tuple of str
        ``"section.field"`` names of the model, or ``("chamfer",)``.
    mode : {"scale", "set", "add"}
    distribution : {"uniform", "normal", "discrete"}
    low, high : float
        The range of the drawn variable (the bounds of a uniform, the truncation of a normal).
    mean, std : float
        Of a normal (else nan).
    values, weights : tuple
        Of a discrete distribution (weights sum to 1).
    transform : str
        ``""`` or ``"vogel"``: the variable is an oil temperature [degC] and the factor of a
        ``scale`` entry is ``exp(B/(T + C) - B/(T_ref + C))``.
    vogel : tuple
        ``(B [K], C [K], T_ref [degC])`` of the Vogel transform.
    unit : str
        Unit of the drawn variable (``"-"`` for a factor).
    source : str
    """

    name: str
    fields: tuple
    mode: str
    distribution: str
    low: float = math.nan
    high: float = math.nan
    mean: float = math.nan
    std: float = math.nan
    values: tuple = ()
    weights: tuple = ()
    transform: str = ""
    vogel: tuple = ()
    unit: str = "-"
    source: str = ""

    def draw(self, rng: np.random.Generator) -> float:
        """One value of the variable."""
        if self.distribution == "uniform":
            return float(rng.uniform(self.low, self.high))
        if self.distribution == "discrete":
            return float(self.values[rng.choice(len(self.values), p=np.asarray(self.weights))])
        for _ in range(MAX_REDRAWS):
            v = float(rng.normal(self.mean, self.std))
            if self.low <= v <= self.high:
                return v
        raise InputError(f"entry '{self.name}': no draw of normal({self.mean:g}, {self.std:g}) fell in "
                         f"{self.low:g} .. {self.high:g} in {MAX_REDRAWS} tries")

    def factor(self, v: float) -> float:
        """The multiplier of a ``scale`` entry for the drawn value ``v``."""
        if self.transform != "vogel":
            return v
        b, c, t_ref = self.vogel
        return math.exp(b / (v + c) - b / (t_ref + c))

    def apply(self, v: float, nominal: dict) -> dict:
        """``{field: value}`` for the drawn ``v``, from the nominal field values ``nominal``."""
        if self.fields == (CHAMFER,):
            return {CHAMFER: int(v)}
        if self.mode == "set":
            return {f: v for f in self.fields}
        if self.mode == "add":
            return {f: nominal[f] + v for f in self.fields}
        return {f: nominal[f] * self.factor(v) for f in self.fields}

    def extremes(self) -> tuple:
        """The values whose images bound the fields' values (the ends of the range, or every value)."""
        return self.values if self.distribution == "discrete" else (self.low, self.high)


@dataclass(frozen=True)
class Member:
    """One drawn parameter set: ``index`` in the sample, the variable of each entry, the chamfer alignment."""

    index: int
    draws: dict
    chamfer: int = 1


@dataclass(frozen=True)
class Distribution:
    """A parameter distribution, checked against one model's nominal values."""

    entries: tuple
    source: str
    description: str = ""

    def sample(self, n: int, seed: int, first: int = 0) -> list[Member]:
        """Members ``first .. first + n - 1`` drawn with ``seed`` (each from its own stream)."""
        out = []
        for k in range(first, first + n):
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k,)))
            draws = {e.name: e.draw(rng) for e in self.entries}
            chamfer = next((int(draws[e.name]) for e in self.entries if e.fields == (CHAMFER,)), 1)
            out.append(Member(k, draws, chamfer))
        return out

    def overrides(self, p: params_mod.PowertrainParams, member: Member) -> dict:
        """The field values of ``member`` on the nominal set ``p`` (the chamfer left out)."""
        nominal = params_mod.flat(p)
        out = {}
        for e in self.entries:
            out.update(e.apply(member.draws[e.name], nominal))
        out.pop(CHAMFER, None)
        return out

    def member_params(self, p: params_mod.PowertrainParams, member: Member) -> params_mod.PowertrainParams:
        """``p`` with ``member``'s values, validated like a model file.

        Raises
        ------
        InputError
            The drawn set is outside a field's range or breaks a rule between fields: the
            member is refused (one line naming the file, the member and the field).
        """
        try:
            return params_mod.replace(p, self.overrides(p, member))
        except InputError as exc:
            raise InputError(f"{self.source}: member {member.index} of the sample is refused: {exc}") from None

    def given(self, member: Member, vary: dict) -> "Distribution":
        """The distribution of the shifts of one gearbox: ``member`` with only the entries in ``vary`` drawn.

        An entry named in ``vary`` with ``None`` keeps its whole range (a variable that is new
        at every shift, such as where a dog tooth lands); with a number ``h`` it is drawn
        uniformly in ``member``'s value +- ``h``, inside the entry's range (a variable that
        drifts about the gearbox's value, in the entry's unit). Every other entry is fixed at
        ``member``'s draw.

        Raises
        ------
        InputError
            A name in ``vary`` that is no entry, or a half-width that is not positive.
        """
        names = {e.name for e in self.entries}
        unknown = sorted(set(vary) - names)
        if unknown:
            raise InputError(f"{self.source}: no entry named {unknown[0]!r} (entries: {', '.join(sorted(names))})")
        out = []
        for e in self.entries:
            v = member.draws[e.name]
            if e.name not in vary:
                out.append(_fixed(e, v))
            elif vary[e.name] is None:
                out.append(e)
            else:
                h = _number(vary[e.name], f"{self.source}: half-width of '{e.name}'")
                if h <= 0:
                    raise InputError(f"{self.source}: half-width of '{e.name}' must be positive, got {h:g}")
                lo, hi = min(e.extremes()), max(e.extremes())
                out.append(_fixed(e, v) if e.distribution == "discrete" else
                           replace(e, distribution="uniform", low=max(lo, v - h), high=min(hi, v + h),
                                   mean=math.nan, std=math.nan))
        return Distribution(tuple(out), self.source, f"member {member.index} of {self.source}, shift to shift")


def _fixed(e: Entry, v: float) -> Entry:
    """``e`` with the single value ``v`` (its fields and transform kept, so it applies ``v`` as ``e`` does)."""
    return replace(e, distribution="discrete", values=(float(v),), weights=(1.0,), low=math.nan, high=math.nan,
                   mean=math.nan, std=math.nan)


def _number(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v):
        raise InputError(f"{where} must be a finite number, got {v!r}")
    return float(v)


ENTRY_KEYS = {"name", "fields", "mode", "distribution", "low", "high", "mean", "std", "values", "weights",
              "transform", "vogel_b_k", "vogel_c_k", "reference_c", "unit", "source"}


def _entry(data, i: int, src: str, p: params_mod.PowertrainParams) -> Entry:
    where = f"{src}: entry[{i}]"
    if not isinstance(data, dict):
        raise InputError(f"{where} must be a table ([[entry]])")
    for key in data:
        if key not in ENTRY_KEYS:
            raise InputError(f"{where}: unknown key '{key}' (known: {', '.join(sorted(ENTRY_KEYS))})")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"{where}: missing 'name'")
    where = f"{src}: entry[{i}] '{name}'"
    source = data.get("source")
    if not isinstance(source, str) or not source.strip():
        raise InputError(f"{where}: missing 'source' (where the range comes from, or why it is plausible)")
    fields_ = data.get("fields")
    if isinstance(fields_, str):
        fields_ = [fields_]
    if not isinstance(fields_, list) or not fields_ or not all(isinstance(f, str) for f in fields_):
        raise InputError(f"{where}: 'fields' must be a non-empty list of 'section.field' names")
    known = params_mod.flat(p)
    for f in fields_:
        if f != CHAMFER and f not in known:
            raise InputError(f"{where}: unknown field '{f}' (not a scalar parameter of {p.source})")
    if CHAMFER in fields_ and len(fields_) > 1:
        raise InputError(f"{where}: '{CHAMFER}' (the chamfer alignment) is drawn by an entry of its own")
    mode = data.get("mode", "scale")
    if mode not in MODES:
        raise InputError(f"{where}: mode = {mode!r} is not one of {', '.join(MODES)}")
    dist = data.get("distribution")
    if dist not in DISTRIBUTIONS:
        raise InputError(f"{where}: distribution = {dist!r} is not one of {', '.join(DISTRIBUTIONS)}")
    need = {"uniform": ("low", "high"), "normal": ("mean", "std", "low", "high"), "discrete": ("values",)}[dist]
    for key in need:
        if key not in data:
            raise InputError(f"{where}: a {dist} distribution needs '{key}'")
    for key in {"low", "high", "mean", "std", "values", "weights"} - set(need) - ({"weights"} if dist == "discrete"
                                                                                  else set()):
        if key in data:
            raise InputError(f"{where}: '{key}' does not belong to a {dist} distribution")
    kw = {k: _number(data[k], f"{where}: {k}") for k in ("low", "high", "mean", "std") if k in data}
    if dist != "discrete" and not kw["low"] < kw["high"]:
        raise InputError(f"{where}: low = {kw['low']:g} must be below high = {kw['high']:g}")
    if dist == "normal":
        if not kw["std"] > 0:
            raise InputError(f"{where}: std = {kw['std']:g} must be positive")
        mass = 0.5 * (math.erf((kw["high"] - kw["mean"]) / (kw["std"] * math.sqrt(2)))
                      - math.erf((kw["low"] - kw["mean"]) / (kw["std"] * math.sqrt(2))))
        if mass < 1e-3:
            raise InputError(f"{where}: normal({kw['mean']:g}, {kw['std']:g}) has {mass:.2g} of its mass in "
                             f"{kw['low']:g} .. {kw['high']:g}")
    if dist == "discrete":
        vals = data["values"]
        if not isinstance(vals, list) or not vals:
            raise InputError(f"{where}: 'values' must be a non-empty list")
        kw["values"] = tuple(_number(v, f"{where}: values[{j}]") for j, v in enumerate(vals))
        w = data.get("weights", [1.0] * len(vals))
        if not isinstance(w, list) or len(w) != len(vals):
            raise InputError(f"{where}: 'weights' must be a list of {len(vals)} numbers, one per value")
        w = [_number(x, f"{where}: weights[{j}]") for j, x in enumerate(w)]
        if any(x < 0 for x in w) or sum(w) <= 0:
            raise InputError(f"{where}: weights must be >= 0 with a positive sum")
        kw["weights"] = tuple(x / sum(w) for x in w)
    transform = data.get("transform", "")
    if transform not in ("", "vogel"):
        raise InputError(f"{where}: transform = {transform!r} is not 'vogel'")
    if transform:
        if mode != "scale":
            raise InputError(f"{where}: the vogel transform gives a factor: mode must be 'scale'")
        for key in ("vogel_b_k", "vogel_c_k", "reference_c"):
            if key not in data:
                raise InputError(f"{where}: the vogel transform needs '{key}'")
        kw["vogel"] = tuple(_number(data[k], f"{where}: {k}") for k in ("vogel_b_k", "vogel_c_k", "reference_c"))
        if min(kw.get("low", min(kw.get("values", (0,)))), kw["vogel"][2]) + kw["vogel"][1] <= 0:
            raise InputError(f"{where}: temperatures must stay above -vogel_c_k = {-kw['vogel'][1]:g} degC")
    elif any(k in data for k in ("vogel_b_k", "vogel_c_k", "reference_c")):
        raise InputError(f"{where}: vogel_b_k, vogel_c_k and reference_c belong to transform = 'vogel'")
    unit = data.get("unit", "degC" if transform else "-")
    if not isinstance(unit, str):
        raise InputError(f"{where}: unit must be a string")
    e = Entry(name, tuple(fields_), mode, dist, transform=transform, unit=unit, source=source, **kw)
    if e.fields == (CHAMFER,):
        if mode != "set" or dist != "discrete" or not set(e.values) <= {1.0, -1.0}:
            raise InputError(f"{where}: the chamfer alignment is a discrete 'set' of +1 and -1")
        return e
    for v in e.extremes():  # the images of the range: every one must be a valid model
        values = e.apply(v, known)
        try:
            params_mod.replace(p, values)
        except InputError as exc:
            shown = ", ".join(f"{f} = {x:g}" for f, x in values.items())
            raise InputError(f"{where}: the range reaches {v:g} {unit} ({shown}), which {p.source} rejects: "
                             f"{str(exc).split(': ', 1)[-1]}") from None
    return e


def load(path: str | Path, p: params_mod.PowertrainParams) -> Distribution:
    """Load and check a distribution file against the nominal parameter set ``p``.

    Raises
    ------
    InputError
        One line naming the file and the entry: bad TOML, an unknown key or field, a
        missing source, a distribution without its parameters, a range whose ends the
        model rejects.
    """
    path = Path(path)
    src = str(path)
    data = params_mod.read_toml(path, "distribution file")
    for key in data:
        if key not in ("spread", "entry"):
            raise InputError(f"{src}: unknown table [{key}] (a distribution file holds [spread] and [[entry]])")
    head = data.get("spread", {})
    if not isinstance(head, dict) or any(k != "description" for k in head):
        raise InputError(f"{src}: [spread] holds only 'description'")
    entries = data.get("entry")
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{src}: no [[entry]] tables")
    out = tuple(_entry(e, i, src, p) for i, e in enumerate(entries))
    names = [e.name for e in out]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup:
        raise InputError(f"{src}: entry name '{dup}' is used twice")
    moved = [f for e in out for f in e.fields]
    again = next((f for f in moved if moved.count(f) > 1), None)
    if again:
        raise InputError(f"{src}: field '{again}' is moved by two entries; give it one")
    return Distribution(out, src, str(head.get("description", "")))


def resolve(path: str | Path | None) -> Path:
    """A distribution argument (None, a name in ``models/`` or a path) as a file."""
    return DEFAULT_SPREAD if path is None else params_mod.resolve_named(path, params_mod.MODELS_DIR)


# ----------------------------------------------------------------------------- plan


@dataclass(frozen=True)
class SpreadCase(sweep.Case):
    """A sweep case that is member ``member`` of the sample, for the row ``label`` and ``evaluation``."""

    label: str = field(default="", compare=False)
    evaluation: str = field(default="", compare=False)
    member: int = field(default=0, compare=False)

    def fields(self) -> dict:
        return {"label": self.label, "evaluation": self.evaluation, "member": self.member, **super().fields()}


@dataclass(frozen=True)
class Item:
    """A profile of a spread study: its row ``name``, the profile, and its baseline's row name (or "").

    ``same_as`` names an earlier row with the same profile (the optimiser keeps one optimum
    for several bounds): that row's runs are this one's, run once.
    """

    name: str
    profile: Profile
    baseline: str = ""
    nominal_time_s: float | None = None
    same_as: str = ""


@dataclass(frozen=True)
class Plan:
    """Profiles x evaluations x members of one model and distribution."""

    params: params_mod.PowertrainParams
    distribution: Distribution
    items: tuple
    evaluations: tuple
    members: tuple
    seed: int
    rtol: float = 1e-8
    atol: float = 1e-10
    compiled: bool = False
    model_toml: str = field(default="", repr=False)

    def cases(self) -> list[SpreadCase]:
        """Every run, member by member (so that the finished runs of an interrupted study are a prefix sample),
        one model variant at a time; a worker keeps a simulator per profile shape (:data:`dctctrl.sweep.CACHE_SIZE`)."""
        sha = hashlib.sha256(self.model_toml.encode()).hexdigest()[:16]
        out = []
        for ev in self.evaluations:
            variant, fixed = MODEL_VARIANTS[ev]
            base = params_mod.replace(self.params, dict(fixed)) if fixed else self.params
            for m in self.members:
                values = {**dict(fixed), **self.distribution.overrides(base, m)}
                over = tuple(sorted(values.items()))
                for it in (it for it in self.items if not it.same_as):
                    out.append(SpreadCase(self.params.name, self.params.source, sha, variant,
                                          it.profile.max_pressure(), "+" if m.chamfer > 0 else "-", over, self.rtol,
                                          self.atol, self.model_toml, self.compiled, it.profile, it.name,
                                          label=it.name, evaluation=ev, member=m.index))
        rank = {v: i for i, v in enumerate(("backlash", "backlash-damped", "no-backlash"))}
        return sorted(out, key=lambda c: (rank[c.evaluation], c.member, c.run_profile.n_segments, c.label))

    @property
    def runs(self) -> int:
        """Engagements the plan runs (a profile given twice runs once)."""
        return sum(not it.same_as for it in self.items) * len(self.evaluations) * len(self.members)

    def header(self) -> list[str]:
        over = sorted({n for ev in self.evaluations for n, _ in MODEL_VARIANTS[ev][1]}
                      | {f for e in self.distribution.entries for f in e.fields if f != CHAMFER})
        clonk = [f"clonk_{b}_rad_s" for b in [f"SH{i + 1}" for i in range(self.params.propshaft.elements)]]
        return ["case_id", "label", "evaluation", "member", "model", "variant", "pressure_pa", "profile",
                "profile_sha", "chamfer", *over, "rtol", "atol", "engagement_time_s", *clonk, "clonk_max_rad_s",
                "lockup_impulse_nms", "second_bump_ratio", *sweep.META_COLUMNS]


def constant_label(p_pa: float) -> str:
    return f"constant_{p_pa / 1e6:g}MPa"


def parse_profiles(args: list[str], p: params_mod.PowertrainParams) -> list[tuple[str, Profile]]:
    """``(name, profile)`` of each argument: a pressure (``5MPa``: a constant), a name in ``controllers/``
    or a profile file. Raises :class:`InputError` naming the argument."""
    out = []
    for a in args:
        try:
            prof = profiles.constant(profiles.parse_pressure(a, "PROFILE"), source=f"the constant {a}")
            name = constant_label(prof.p)
        except InputError:
            path = profiles.resolve_profile(a)
            if not path.is_file():
                raise InputError(f"PROFILE {a!r}: not a pressure, a profile in controllers/ or a file") from None
            prof = profiles.load_profile(path)
            name = constant_label(prof.p) if prof.kind == "constant" else path.stem
        profiles.check_limit(prof, p.actuator.p_max, f"{prof.source} (actuator.p_max of {p.source})")
        out.append((name, prof))
    return out


def make_plan(p: params_mod.PowertrainParams, named: list[tuple[str, Profile]], distribution: Distribution,
              n: int = DEFAULT_N, seed: int = DEFAULT_SEED, evaluations=DEFAULT_EVALUATIONS,
              baseline: str = "equal-time", rtol: float = 1e-8, atol: float = 1e-10, compiled: bool = False,
              first: int = 0, log=None) -> Plan:
    """The runs of a spread study, checked before anything runs.

    Parameters
    ----------
    p : PowertrainParams
        As loaded from its file (the workers read that file's text).
    named : list of (str, Profile)
        The profiles, with their row names.
    distribution : Distribution
        As :func:`load` gave it for ``p``.
    n, seed, first : int
        The sample: members ``first .. first + n - 1`` of ``seed``.
    evaluations : iterable of str
        Keys of :data:`MODEL_VARIANTS`.
    baseline : str
        ``"equal-time"`` (each non-constant profile against the constant of its nominal
        engagement time without backlash, found by bisection), ``"none"``, or a pressure
        (``"5MPa"``) every profile is set against.
    log : callable(str), optional
        Told what the plan computes (the equal-time constants).

    Every profile's nominal engagement time (no backlash, nominal parameters, chamfer +)
    is run here once: the sample's figures are read against it.

    Raises
    ------
    InputError
        A bad count, evaluation, baseline, a repeated name, a refused member.
    """
    from dctctrl import ocp
    from dctctrl.simulate import Simulator

    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise InputError(f"--n {n!r}: a spread needs at least 2 members")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"--seed {seed!r} must be an integer >= 0")
    evaluations = tuple(evaluations)
    for ev in evaluations:
        if ev not in MODEL_VARIANTS:
            raise InputError(f"--model-variant {ev!r} is not one of {', '.join(MODEL_VARIANTS)}")
    if not named:
        raise InputError("give at least one PROFILE")
    text = Path(p.source).read_text(encoding="utf-8")
    members = tuple(distribution.sample(n, seed, first))
    for ev in evaluations:  # refuse a bad member before anything runs
        fixed = dict(MODEL_VARIANTS[ev][1])
        base = params_mod.replace(p, fixed) if fixed else p
        for m in members:
            distribution.member_params(base, m)
    by_key: dict = {}  # profile key -> the row that runs it (the first of its names)
    for name, prof in named:
        if name in by_key.values():
            raise InputError(f"{prof.source}: profile name {name!r} is given twice")
        by_key.setdefault(sweep.profile_key(prof), name)
    fixed_baseline = None
    if baseline not in ("equal-time", "none"):
        fixed_baseline = profiles.constant(profiles.parse_pressure(baseline, "--baseline"),
                                           source=f"--baseline {baseline}")
        profiles.check_limit(fixed_baseline, p.actuator.p_max, f"--baseline {baseline} (actuator.p_max of {p.source})")
    nominal = {}
    sims = {}

    def nominal_time(prof):
        key = sweep.profile_key(prof)
        if key not in nominal:
            shape = prof.n_segments
            if shape not in sims:
                sims[shape] = Simulator(p, prof)
            nominal[key] = sims[shape].run(profile=prof).engagement_time_s
        return nominal[key]

    items, extra = [], []

    def baseline_of(name, prof) -> str:
        """The row name of ``prof``'s baseline, added as a row of its own if no profile given is it."""
        if fixed_baseline is not None:
            base = fixed_baseline
        elif baseline == "equal-time" and prof.kind != "constant":
            t = nominal_time(prof)
            if log:
                log(f"{name}: nominal engagement {t * 1e3:.2f} ms; bisecting the constant of equal time")
            pc = round(ocp.constant_of_time(p, t) / 1e3) * 1e3  # to 1 kPa, a pressure a user can type
            base = profiles.constant(pc, source=f"the constant of {name}'s engagement time")
        else:
            return ""
        key = sweep.profile_key(base)
        if key not in by_key:
            by_key[key] = constant_label(base.p)
            extra.append(Item(by_key[key], base, "", nominal_time(base)))
        return "" if by_key[key] == name else by_key[key]

    for name, prof in named:
        first = by_key[sweep.profile_key(prof)]
        items.append(Item(name, prof, baseline_of(name, prof), nominal_time(prof), "" if first == name else first))
    return Plan(p, distribution, tuple(items + extra), evaluations, members, seed, float(rtol), float(atol),
                bool(compiled), text)


# ----------------------------------------------------------------------------- statistics


def describe(values) -> dict:
    """``n``, mean, standard error of the mean, std, median, 90th percentile, min and max of ``values``."""
    v = np.asarray([x for x in values if x is not None and not math.isnan(x)], dtype=float)
    if not v.size:
        return {"n": 0, "mean": None, "sem": None, "std": None, "median": None, "p90": None, "min": None,
                "max": None}
    out = studies.spread(v)
    if v.size == 1:  # one value has no spread
        out.update(std=None, sem=None)
    return {**out, "median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "min": float(v.min()),
            "max": float(v.max())}


def paired(mine: dict, theirs: dict) -> dict:
    """A profile against its baseline on the members both ran: ``{member: clonk}`` each.

    Returns ``paired`` (how many members), ``beats_baseline_share`` (the fraction in which
    ``mine`` is below ``theirs``) and ``clonk_ratio_to_baseline`` (the ratio of their means),
    both None without a common member.
    """
    both = sorted(set(mine) & set(theirs))
    if not both:
        return {"paired": 0, "beats_baseline_share": None, "clonk_ratio_to_baseline": None}
    a, b = np.array([mine[k] for k in both]), np.array([theirs[k] for k in both])
    return {"paired": len(both), "beats_baseline_share": float(np.mean(a < b)),
            "clonk_ratio_to_baseline": float(a.mean() / b.mean()) if b.mean() > 0 else None}


def statistics(plan: Plan, rows: list[dict]) -> list[dict]:
    """One entry per profile and evaluation from the runs' rows (``spread.csv``).

    ``beats_baseline_share`` is the fraction of the members where both ran in which the
    profile's clonk is below its baseline's; ``clonk_ratio_to_baseline`` the ratio of the
    two means over those members.
    """
    runs = {}
    for r in rows:
        runs.setdefault((r["label"], r["evaluation"]), {})[int(r["member"])] = r
    out = []
    for ev in plan.evaluations:
        for it in plan.items:
            mine = runs.get((it.same_as or it.name, ev), {})
            ok = {k: r for k, r in mine.items() if r["status"] == "ok"}
            entry = {"profile": it.name, "evaluation": ev, "members": len(plan.members), "ok": len(ok),
                     "failed": sorted(k for k, r in mine.items() if r["status"] != "ok"),
                     "clonk_max_rad_s": describe(sweep.number(r["clonk_max_rad_s"]) for r in ok.values()),
                     "engagement_time_s": describe(sweep.number(r["engagement_time_s"]) for r in ok.values()),
                     "baseline": it.baseline or None, **paired({}, {})}
            failures = [r["status"] for r in mine.values() if r["status"] != "ok"]
            entry["first_failure"] = failures[0] if failures else None
            if it.baseline:
                theirs = runs.get((it.baseline, ev), {})
                entry.update(paired(*({k: sweep.number(r["clonk_max_rad_s"]) for k, r in rs.items()
                                       if r["status"] == "ok"} for rs in (ok, theirs))))
            out.append(entry)
    return out


# ----------------------------------------------------------------------------- running


def run(plan: Plan, out: str | Path, workers: int | None = None, scheduler: str | None = None,
        progress: bool | None = None) -> dict:
    """Run every case of ``plan`` not yet in ``out/spread.csv``, then write the results; returns the summary.

    Raises as :func:`dctctrl.sweep.run_cases` (``SweepStopped`` keeps the finished runs).
    """
    cases = plan.cases()

    def finish(out_dir, table_path, ids, resumed, new_rows, wall, engine):
        rows = {r["case_id"]: r for r in sweep.read_rows(table_path)[1] if r.get("case_id") in ids}
        return write_results(plan, [rows[c.case_id] for c in cases if c.case_id in rows], Path(out_dir),
                             {"resumed": len(resumed), "computed": len(new_rows), "wall_s": wall,
                              **sweep.run_stats(new_rows, wall, engine)})

    return sweep.run_cases(cases, plan.header(), out, finish, workers, scheduler, progress, desc="spread",
                           table_name=SPREAD_CSV, summary_files=SUMMARY_FILES, order=lambda todo, w: todo)


def summary(plan: Plan, rows: list[dict], run_info: dict, out: Path) -> dict:
    """The JSON contract of ``dctctrl spread --json``."""
    return {
        "model": plan.params.name, "source": plan.params.source, "distribution": plan.distribution.source,
        "seed": plan.seed, "n": len(plan.members), "first_member": plan.members[0].index,
        "evaluations": list(plan.evaluations),
        "profiles": [{"name": it.name, "kind": it.profile.kind, "source": it.profile.source,
                      "baseline": it.baseline or None, "nominal_engagement_time_s": it.nominal_time_s,
                      "same_as": it.same_as or None}
                     for it in plan.items],
        "statistics": statistics(plan, rows),
        "counts": {"total": plan.runs, "ok": sum(r["status"] == "ok" for r in rows),
                   "failed": sum(r["status"] != "ok" for r in rows), "resumed": run_info["resumed"],
                   "computed": run_info["computed"]},
        **{k: run_info[k] for k in ("wall_s", "cpu_s", "engine", "workers", "scheduler")},
        "files": [SPREAD_CSV, *SUMMARY_FILES], "results_dir": str(out),
    }


def write_results(plan: Plan, rows: list[dict], out: Path, run_info: dict) -> dict:
    """``summary.json``, ``members.csv``, ``spread.png`` and ``report.md`` beside ``spread.csv``."""
    s = summary(plan, rows, run_info, out)
    names = [e.name for e in plan.distribution.entries]
    fields_ = sorted({f for e in plan.distribution.entries for f in e.fields if f != CHAMFER})
    member_rows = []
    for m in plan.members:
        values = plan.distribution.overrides(plan.params, m)
        member_rows.append([m.index, "+" if m.chamfer > 0 else "-", *[m.draws[n] for n in names],
                            *[values[f] for f in fields_]])
    sweep.atomic_write(out / "members.csv", lambda tmp: report.write_csv(
        tmp, ["member", "chamfer", *[f"{n} [{e.unit}]" for n, e in zip(names, plan.distribution.entries)],
              *fields_], member_rows))
    sweep.atomic_write(out / "spread.png", lambda tmp: plot(plan, rows, tmp))
    sweep.atomic_write(out / "report.md", lambda tmp: tmp.write_text(markdown(plan, s)))
    sweep.atomic_write(out / "summary.json", lambda tmp: report.write_json(tmp, s))
    return s


def plot(plan: Plan, rows: list[dict], path: Path | None = None):
    """Box plots of clonk and engagement time per profile, one row of axes per evaluation.

    Written to ``path``; without one, the figure is returned.
    """
    import matplotlib.pyplot as plt

    evs = plan.evaluations
    fig, axes = plt.subplots(len(evs), 2, figsize=(12, 3.2 * len(evs) + 1), squeeze=False)
    labels = [it.name for it in plan.items]
    runs_of = {it.name: it.same_as or it.name for it in plan.items}
    for i, ev in enumerate(evs):
        for j, (key, scale, unit) in enumerate((("clonk_max_rad_s", 1.0, "clonk max [rad/s]"),
                                                ("engagement_time_s", 1e3, "engagement time [ms]"))):
            data = [[scale * sweep.number(r[key]) for r in rows if r["label"] == runs_of[name] and r["evaluation"] == ev
                     and r["status"] == "ok"] for name in labels]
            ax = axes[i][j]
            ax.boxplot([d if d else [math.nan] for d in data], whis=(10, 90), showmeans=True, showfliers=True)
            ax.set_xticks(range(1, len(labels) + 1), labels, rotation=45, ha="right", fontsize=7)
            ax.set_ylabel(unit)
            ax.set_title(f"{ev}: whiskers 10th..90th percentile, triangle the mean", fontsize=9)
            ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{plan.params.name} over the spread {Path(plan.distribution.source).name}: "
                 f"{len(plan.members)} members, seed {plan.seed}")
    fig.tight_layout()
    return report.finish(fig, path)


def _f(v, spec=".4g", scale=1.0) -> str:
    return "" if v is None else format(scale * v, spec)


def table_rows(stats: list[dict], evaluation: str) -> list[list[str]]:
    """The report's rows of one evaluation (clonk [rad/s], time [ms], share in %)."""
    out = []
    for s in stats:
        if s["evaluation"] != evaluation:
            continue
        c, t = s["clonk_max_rad_s"], s["engagement_time_s"]
        share = "" if s["beats_baseline_share"] is None else f"{100 * s['beats_baseline_share']:.0f}% of {s['paired']}"
        out.append([s["profile"], f"{s['ok']}/{s['members']}", _f(c["mean"]), _f(c["sem"], ".2g"), _f(c["median"]),
                    _f(c["p90"]), _f(t["mean"], ".2f", 1e3), _f(t["median"], ".2f", 1e3), _f(t["p90"], ".2f", 1e3),
                    s["baseline"] or "", share, _f(s["clonk_ratio_to_baseline"], ".3f")])
    return out


TABLE_HEADER = ["profile", "ok", "clonk mean", "SE", "median", "p90", "time mean [ms]", "median [ms]", "p90 [ms]",
                "baseline", "quieter than baseline", "mean clonk / baseline's"]


def markdown(plan: Plan, s: dict) -> str:
    """``report.md``."""
    from dctctrl.report import markdown_table

    d = plan.distribution
    entries = markdown_table(["entry", "fields", "mode", "distribution", "source"],
                             [[e.name, ", ".join(e.fields), e.mode + (" (Vogel)" if e.transform else ""),
                               (f"uniform {e.low:g} .. {e.high:g} {e.unit}" if e.distribution == "uniform" else
                                f"normal({e.mean:g}, {e.std:g}) in {e.low:g} .. {e.high:g} {e.unit}"
                                if e.distribution == "normal" else
                                "discrete " + ", ".join(f"{v:g}" for v in e.values)), e.source] for e in d.entries])
    parts = [f"# {plan.params.name} over the production spread\n",
             f"Model `{plan.params.source}`, distribution `{d.source}` ({d.description}); {len(plan.members)} "
             f"members (numbers {plan.members[0].index}..{plan.members[-1].index} of seed {plan.seed}). Clonk is "
             "the maximum over the propshaft elements of the 300-5000 Hz RMS speed in the 100 ms after lock-up "
             "[rad/s]; a profile is quieter than its baseline on a member when its clonk there is lower.\n",
             f"* runs: {s['counts']['ok']} ok, {s['counts']['failed']} failed; {s['counts']['computed']} computed "
             f"now, {s['counts']['resumed']} resumed; wall {s['wall_s']:.1f} s, CPU {s['cpu_s']:.1f} s on "
             f"{s['workers']} {s['engine'] or 'no'} workers\n",
             "![clonk and engagement time over the spread](spread.png)\n"]
    for ev in plan.evaluations:
        note = (" With the near-elastic calibrated contacts the rattle is chaotic: each member's clonk is one "
                "draw; quote the mean with its SE." if ev == "backlash" else "")
        parts.append(f"## {ev}\n\n{note}\n\n" + markdown_table(TABLE_HEADER, table_rows(s["statistics"], ev)))
    failed = [st for st in s["statistics"] if st["failed"]]
    if failed:
        parts.append("## Failed runs\n\n" + "\n".join(
            f"* {st['profile']} ({st['evaluation']}), members {', '.join(map(str, st['failed']))}: "
            f"{st['first_failure']}" for st in failed) + "\n")
    parts.append("## The distribution\n\n" + entries)
    parts.append(f"Data: [{SPREAD_CSV}]({SPREAD_CSV}) (every run), [members.csv](members.csv) (the sample), "
                 "[summary.json](summary.json)\n")
    return "\n".join(parts)


# calling the module runs the Python API's study of the same name (dctctrl.api.spread)
from dctctrl.workflows import callable_module  # noqa: E402 - the module is complete here

callable_module(__name__)
