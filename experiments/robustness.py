"""Robustness of the shaped optimum: does it still beat the constant pressure of equal time off-nominal?

Run: ``dctctrl run robustness [--quick]`` (issue 9, item 7). Two line-pressure
profiles are re-evaluated on the no-backlash model at perturbed parameters:

* **the shaped optimum**: by default the point of the saved front
  ``controllers/optimal/<model>/front.json`` (``dctctrl optimize``'s JSON, its
  profile TOML beside it) that is verified and whose engagement time is closest
  to that of constant :data:`REFERENCE_PRESSURE_PA` (simulated here, not read
  from anywhere); :func:`run` also takes a profile TOML directly;
* **the constant pressure of equal engagement time**: found by bisection on the
  constant pressure until its nominal engagement time is within :data:`TIME_RTOL`
  of the optimum's nominal one (engagement time falls monotonically with
  pressure). That pressure is then held fixed at every perturbation.

Perturbations (each against the nominal reference model, chamfer ``+``):

* **cone friction +-20%**: ``synchronizer.mu_dynamic`` and ``synchronizer.mu_static``
  scaled by the same factor, so ``mu_dynamic <= mu_static`` (which the loader
  enforces) still holds;
* **chamfer alignment**: ``Simulator.run(chamfer=-1)`` against the nominal ``+1``;
* **oil viscosity +-30%** (a change of oil temperature): the fields whose force is
  linear in the dynamic viscosity of the oil, scaled by the same factor:

  - ``synchronizer.oil_viscosity`` [Pa s], the cone's oil film: the viscous drag
    ``4 pi eta R^3 b w / h`` across the open gap in free fly and the wiping film,
    and the squeeze rate ``dh/dt = -F_n h^3 / (2 pi eta R b^3)`` that sets how long
    the cone takes to run dry;
  - ``clutch2.drag_c`` [N m s/rad], the viscous (Couette) drag of the open wet
    clutch 2, proportional to viscosity for a fixed plate gap.

  Not scaled: ``clutch2.drag_torque`` [N m], the saturated drag at large slip,
  which stands for the ruptured, aerated film and has no linear viscosity law;
  the churning losses ``gear*.loss_c`` and ``final_drive.loss_c_*``, which grow
  far less than linearly with viscosity; and the hydraulics, whose orifices are
  turbulent above ``actuator.laminar_pressure``.

Reported per perturbation: engagement time, clonk max and second-bump ratio of
both profiles, each one's relative move from its own nominal, and whether the
optimum still dominates the constant (:func:`dominates`). Writes
``robustness.csv``, ``robustness.md`` (table and a verdict computed from the
numbers) and ``robustness.png`` (engagement time against clonk, one marker per
perturbation, lines from each profile's nominal point to its perturbed ones).

Quick mode: the nominal and friction +20% only, solver tolerances
:data:`dctctrl.studies.QUICK_OPTIONS`; the bisection keeps :data:`TIME_RTOL`.
Full mode: every perturbation, :data:`dctctrl.studies.FULL_OPTIONS`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib.pyplot as plt
from matplotlib.lines import Line2D

from dctctrl import params, profiles, report
from dctctrl import studies as E
from dctctrl.errors import InputError
from dctctrl.measures import engagement_measures
from dctctrl.profiles import Profile
from dctctrl.resources import package_dir
from dctctrl.simulate import Options, Simulator

#: The optimum is a no-backlash result (its clonk is the Gramian's), so it is judged on that model.
VARIANT = "no-backlash"
#: Saved fronts, one folder per model: ``<OPTIMAL_DIR>/<model>/front.json``.
OPTIMAL_DIR = package_dir("dctctrl.controllers") / "optimal"
#: The constant pressure whose engagement time picks the front point [Pa] (issue 9's benchmark).
REFERENCE_PRESSURE_PA = 5e6
#: Relative tolerance on the engagement time of the equal-time constant pressure [-].
TIME_RTOL = 1e-3
#: Lower end of the bisection bracket [Pa]; the upper end is the model's ``actuator.p_max``.
#: 1 MPa engages in about 0.12 s, well inside ``Options.t_max``.
BRACKET_LOW_PA = 1e6
#: Bisection stops when the bracket is this narrow relative to its upper end [-], met or not:
#: a jump of the engagement time (a change of stage sequence) cannot be bisected away.
BRACKET_RTOL = 1e-9

FRICTION_FIELDS = ("synchronizer.mu_dynamic", "synchronizer.mu_static")
VISCOSITY_FIELDS = ("synchronizer.oil_viscosity", "clutch2.drag_c")


@dataclass(frozen=True)
class Perturbation:
    """One off-nominal evaluation.

    Attributes
    ----------
    name : str
        Row name (no spaces; also the plot legend).
    description : str
        What changed, in words.
    factors : dict
        ``{"section.field": factor}``: each field's nominal value is multiplied by ``factor`` [-].
    chamfer : int
        Dog-chamfer alignment, +1 or -1.
    """

    name: str
    description: str
    factors: dict = field(default_factory=dict)
    chamfer: int = +1

    def apply(self, p: params.PowertrainParams) -> params.PowertrainParams:
        """``p`` with the fields of :attr:`factors` scaled (re-validated by :func:`dctctrl.params.replace`)."""
        if not self.factors:
            return p
        nominal = params.flat(p)
        return params.replace(p, {f: k * nominal[f] for f, k in self.factors.items()})

    def key(self) -> tuple:
        """The parameter set this perturbation runs on (perturbations that share it share simulators)."""
        return tuple(sorted(self.factors.items()))


def _scaled(fields_, factor):
    return {f: factor for f in fields_}


NOMINAL = Perturbation("nominal", "reference parameters, chamfer +")
PERTURBATIONS = (
    NOMINAL,
    Perturbation("friction-20%", "cone mu_dynamic and mu_static x 0.8", _scaled(FRICTION_FIELDS, 0.8)),
    Perturbation("friction+20%", "cone mu_dynamic and mu_static x 1.2", _scaled(FRICTION_FIELDS, 1.2)),
    Perturbation("chamfer-", "dog-chamfer alignment -", chamfer=-1),
    Perturbation("viscosity-30%", "cone oil viscosity and clutch-2 viscous drag x 0.7", _scaled(VISCOSITY_FIELDS, 0.7)),
    Perturbation("viscosity+30%", "cone oil viscosity and clutch-2 viscous drag x 1.3", _scaled(VISCOSITY_FIELDS, 1.3)),
)
QUICK_PERTURBATIONS = (PERTURBATIONS[0], PERTURBATIONS[2])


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


def _evaluate(sim: Simulator, chamfer: int, profile: Profile | None = None) -> dict:
    """The three measures this study reports, SI units (``second_bump_ratio`` may be None)."""
    m = engagement_measures(sim.run(chamfer, profile=profile))
    return {"engagement_time_s": m.engagement_time_s, "clonk_max_rad_s": m.clonk_max_rad_s,
            "second_bump_ratio": m.second_bump_ratio}


def equal_time_pressure(sim: Simulator, target_s: float, chamfer: int = +1, rtol: float = TIME_RTOL,
                        low_pa: float = BRACKET_LOW_PA, high_pa: float | None = None) -> dict:
    """The constant line pressure whose engagement time is ``target_s``, by bisection.

    Parameters
    ----------
    sim : Simulator
        Built for a :class:`dctctrl.profiles.Constant` profile; every trial runs on it.
    target_s : float
        The engagement time to match [s].
    chamfer : int
        Dog-chamfer alignment of the trials.
    rtol : float
        Stop when ``|t - target_s| <= rtol * target_s`` [-].
    low_pa, high_pa : float
        The bracket [Pa]; ``high_pa`` defaults to the model's ``actuator.p_max``.

    Returns
    -------
    dict
        ``pressure_pa``, its ``measures`` (as :func:`_evaluate`), ``time_mismatch_rel``
        (signed, [-]), ``converged`` and ``trials`` (the ``(pressure_pa,
        engagement_time_s)`` of every run, the bracket ends first).

    Raises
    ------
    InputError
        ``target_s`` is outside the engagement times of the bracket's ends.
    """
    high_pa = sim.params.actuator.p_max if high_pa is None else high_pa
    trials = []

    def trial(p_pa):
        m = _evaluate(sim, chamfer, profiles.constant(p_pa))
        trials.append((p_pa, m["engagement_time_s"]))
        return m

    lo, hi = (low_pa, trial(low_pa)), (high_pa, trial(high_pa))
    # engagement time falls with pressure: the low end is the slow one
    if not hi[1]["engagement_time_s"] <= target_s <= lo[1]["engagement_time_s"]:
        raise InputError(f"no constant pressure in {low_pa / 1e6:g}..{high_pa / 1e6:g} MPa engages in "
                         f"{1e3 * target_s:.3f} ms (those ends take {1e3 * lo[1]['engagement_time_s']:.3f} and "
                         f"{1e3 * hi[1]['engagement_time_s']:.3f} ms)")
    best = min((lo, hi), key=lambda e: abs(e[1]["engagement_time_s"] - target_s))
    while abs(best[1]["engagement_time_s"] - target_s) > rtol * target_s and hi[0] - lo[0] > BRACKET_RTOL * hi[0]:
        mid_pa = 0.5 * (lo[0] + hi[0])
        mid = (mid_pa, trial(mid_pa))
        if mid[1]["engagement_time_s"] > target_s:
            lo = mid
        else:
            hi = mid
        if abs(mid[1]["engagement_time_s"] - target_s) < abs(best[1]["engagement_time_s"] - target_s):
            best = mid
    mismatch = (best[1]["engagement_time_s"] - target_s) / target_s
    return {"pressure_pa": best[0], "measures": best[1], "time_mismatch_rel": mismatch,
            "converged": abs(mismatch) <= rtol, "trials": trials}


def front_optimum(p: params.PowertrainParams, front_path: Path, reference_time_s: float) -> tuple[Path, dict]:
    """The verified point of a saved front whose engagement time is closest to ``reference_time_s``.

    Parameters
    ----------
    p : PowertrainParams
        The model the front must belong to (its ``model`` field is ``p.name``).
    front_path : Path
        ``dctctrl optimize``'s ``front.json``: ``{"model", "variant", "front": [{"max_time_s",
        "engagement_time_s", "clonk_max_rad_s", "verified", "profile"}]}``; a relative
        ``profile`` is taken from the file's folder.
    reference_time_s : float
        The engagement time to be closest to [s].

    Returns
    -------
    (Path, dict)
        The point's profile TOML and the point as saved.

    Raises
    ------
    InputError
        The file is missing or not the optimiser's JSON, belongs to another model or
        variant, or holds no verified point (one line naming the file).
    """
    if not front_path.is_file():
        raise InputError(f"{front_path}: no saved front for model {p.name!r}; run dctctrl optimize first or "
                         "pass the optimum's profile TOML")
    try:
        data = json.loads(front_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{front_path}: not a readable JSON file ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("front"), list):
        raise InputError(f"{front_path}: missing 'front' (a list of optimal points)")
    if data.get("model") != p.name:
        raise InputError(f"{front_path}: model = {data.get('model')!r}, expected {p.name!r}")
    if data.get("variant") != VARIANT:
        raise InputError(f"{front_path}: variant = {data.get('variant')!r}, expected {VARIANT!r}")
    verified = []
    for i, point in enumerate(data["front"]):
        where = f"{front_path}: front[{i}]"
        if not isinstance(point, dict):
            raise InputError(f"{where} must be an object")
        if not isinstance(point.get("verified"), bool):
            raise InputError(f"{where}.verified: missing or not true/false")
        t = point.get("engagement_time_s")
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise InputError(f"{where}.engagement_time_s: missing or not a finite number of seconds")
        if not isinstance(point.get("profile"), str) or not point["profile"].strip():
            raise InputError(f"{where}.profile: missing (the file name of the point's profile TOML)")
        if point["verified"]:
            verified.append(point)
    if not verified:
        raise InputError(f"{front_path}: no verified point in the front")
    point = min(verified, key=lambda q: abs(q["engagement_time_s"] - reference_time_s))
    toml = Path(point["profile"])
    return (toml if toml.is_absolute() else front_path.parent / toml), point


def _rel(x: float, x0: float) -> float:
    return (x - x0) / x0


def _pct(x: float) -> str:
    return f"{100 * x:+.2f}%"


def _verdict(rows: list[dict], p_eq_pa: float) -> str:
    """One paragraph of verdict from the rows: domination count, exceptions and the largest moves."""
    n, won = len(rows), [r for r in rows if r["optimum_dominates"]]
    const = f"the constant {p_eq_pa / 1e6:.3f} MPa"
    if len(won) == n:
        text = f"The shaped optimum dominates {const} at all {n} parameter sets."
    else:
        lost = ", ".join(f"{r['perturbation']} (optimum {1e3 * r['optimum']['engagement_time_s']:.2f} ms / "
                         f"{r['optimum']['clonk_max_rad_s']:.4g} rad/s against "
                         f"{1e3 * r['constant']['engagement_time_s']:.2f} ms / "
                         f"{r['constant']['clonk_max_rad_s']:.4g} rad/s)" for r in rows if not r["optimum_dominates"])
        text = f"The shaped optimum dominates {const} at {len(won)} of {n} parameter sets; not at {lost}."
    off = [r for r in rows if r["perturbation"] != NOMINAL.name]
    if off:
        parts = []
        for who in ("optimum", "constant"):
            for q, label in (("engagement_time", "engagement time"), ("clonk_max", "clonk")):
                worst = max(off, key=lambda r: abs(r[who][f"{q}_change_rel"]))
                parts.append(f"{label} of the {who} by {_pct(worst[who][f'{q}_change_rel'])} "
                             f"({worst['perturbation']})")
        text += " Largest moves from nominal: " + "; ".join(parts) + "."
        ratios = [r["clonk_ratio"] for r in rows]
        text += (f" Clonk of the optimum over the constant's: {min(ratios):.3f} to {max(ratios):.3f} "
                 f"(nominal {rows[0]['clonk_ratio']:.3f}).")
    return text


MARKERS = {"nominal": "o", "friction-20%": "v", "friction+20%": "^", "chamfer-": "s",
           "viscosity-30%": "<", "viscosity+30%": ">"}


def _plot(rows: list[dict], path: Path, title: str) -> None:
    fig, ax = plt.subplots(figsize=(8, 5.5))
    nominal = rows[0]
    for who, color in (("optimum", "C0"), ("constant", "C1")):
        t0, c0 = 1e3 * nominal[who]["engagement_time_s"], nominal[who]["clonk_max_rad_s"]
        for r in rows:
            t, c = 1e3 * r[who]["engagement_time_s"], r[who]["clonk_max_rad_s"]
            if r is not nominal:
                ax.plot([t0, t], [c0, c], color=color, lw=0.8, alpha=0.6)
            ax.plot(t, c, ls="none", marker=MARKERS.get(r["perturbation"], "x"), color=color,
                    ms=9 if r is nominal else 7, mfc=color if r is nominal else "none")
    handles = [Line2D([], [], color="C0", marker="o", label="shaped optimum"),
               Line2D([], [], color="C1", marker="o", label="constant pressure of equal nominal time")]
    handles += [Line2D([], [], color="0.3", ls="none", marker=MARKERS.get(r["perturbation"], "x"),
                       mfc="0.3" if r is nominal else "none", label=r["perturbation"]) for r in rows]
    ax.legend(handles=handles, fontsize=8)
    ax.set(xlabel="engagement time [ms]", ylabel="clonk max [rad/s]", title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


CSV_HEADER = (["perturbation", "description", "chamfer", "constant_pressure [Pa]"]
              + [f"{who}_{q}" for who in ("optimum", "constant")
                 for q in ("engagement_time [ms]", "clonk_max [rad/s]", "second_bump_ratio [-]",
                           "engagement_time_change [-]", "clonk_max_change [-]")]
              + ["clonk_ratio_optimum_over_constant [-]", "optimum_dominates"])


def run(out: Path, quick: bool = False, optimum: Path | None = None, front: Path | None = None) -> dict:
    """Evaluate the optimum and the equal-time constant at every perturbation; write CSV, Markdown and PNG.

    Parameters
    ----------
    out : Path
        Results folder (``dctctrl run`` passes a temporary one it moves into place).
    quick : bool
        Nominal and friction +20% only, at :data:`dctctrl.studies.QUICK_OPTIONS`.
    optimum : Path, optional
        A ``piecewise_linear`` (or any) profile TOML to use as the optimum instead of the saved front's.
    front : Path, optional
        The front to pick the optimum from (default ``controllers/optimal/<model>/front.json``).

    Returns
    -------
    dict
        JSON-able summary: the optimum's source, the constant's pressure and bisection,
        one entry per perturbation, the domination count and the verdict.
    """
    p = params.reference()
    opts: Options = E.QUICK_OPTIONS if quick else E.FULL_OPTIONS
    perts = QUICK_PERTURBATIONS if quick else PERTURBATIONS
    E.log(f"robustness: {len(perts)} parameter sets, {VARIANT}, rtol {opts.rtol:g}")

    # one simulator per (parameter set, profile shape); the constant's is reused across pressures
    sims: dict = {}

    def simulator(pert: Perturbation, kind: str, profile: Profile) -> Simulator:
        k = (pert.key(), kind)
        if k not in sims:
            sims[k] = Simulator(pert.apply(p), profile, VARIANT, opts)
        return sims[k]

    reference_pa = REFERENCE_PRESSURE_PA
    ref = _evaluate(simulator(NOMINAL, "constant", profiles.constant(reference_pa)), NOMINAL.chamfer)
    E.log(f"  constant {reference_pa / 1e6:g} MPa: {1e3 * ref['engagement_time_s']:.3f} ms")
    front_point = None
    if optimum is None:
        front = OPTIMAL_DIR / p.name / "front.json" if front is None else Path(front)
        optimum, front_point = front_optimum(p, front, ref["engagement_time_s"])
    optimum = Path(optimum)
    opt_profile = profiles.load_profile(optimum)

    opt_nominal = _evaluate(simulator(NOMINAL, "optimum", opt_profile), NOMINAL.chamfer)
    E.log(f"  optimum {optimum.name}: {1e3 * opt_nominal['engagement_time_s']:.3f} ms, "
          f"clonk {opt_nominal['clonk_max_rad_s']:.4g} rad/s")
    eq = equal_time_pressure(simulator(NOMINAL, "constant", profiles.constant(reference_pa)),
                             opt_nominal["engagement_time_s"], NOMINAL.chamfer)
    p_eq = eq["pressure_pa"]
    E.log(f"  equal-time constant: {p_eq / 1e6:.4f} MPa after {len(eq['trials'])} runs, engagement "
          f"{1e3 * eq['measures']['engagement_time_s']:.3f} ms ({_pct(eq['time_mismatch_rel'])})")
    constant = profiles.constant(p_eq)

    rows = []
    for pert in perts:
        if pert is NOMINAL:
            o, c = opt_nominal, eq["measures"]
        else:
            o = _evaluate(simulator(pert, "optimum", opt_profile), pert.chamfer)
            c = _evaluate(simulator(pert, "constant", constant), pert.chamfer, constant)
        rows.append({"perturbation": pert.name, "description": pert.description, "factors": dict(pert.factors),
                     "chamfer": pert.chamfer, "optimum": dict(o), "constant": dict(c)})
    for r in rows:
        for who in ("optimum", "constant"):
            m, m0 = r[who], rows[0][who]
            m["engagement_time_change_rel"] = _rel(m["engagement_time_s"], m0["engagement_time_s"])
            m["clonk_max_change_rel"] = _rel(m["clonk_max_rad_s"], m0["clonk_max_rad_s"])
        r["clonk_ratio"] = r["optimum"]["clonk_max_rad_s"] / r["constant"]["clonk_max_rad_s"]
        r["optimum_dominates"] = dominates(r["optimum"]["engagement_time_s"], r["optimum"]["clonk_max_rad_s"],
                                           r["constant"]["engagement_time_s"], r["constant"]["clonk_max_rad_s"])
        E.log(f"  {r['perturbation']}: optimum {1e3 * r['optimum']['engagement_time_s']:.3f} ms / "
              f"{r['optimum']['clonk_max_rad_s']:.4g} rad/s, constant {1e3 * r['constant']['engagement_time_s']:.3f}"
              f" ms / {r['constant']['clonk_max_rad_s']:.4g} rad/s, dominates: {r['optimum_dominates']}")

    def cells(m):
        return [f"{1e3 * m['engagement_time_s']:.4f}", f"{m['clonk_max_rad_s']:.5g}", E.fmt(m["second_bump_ratio"]),
                f"{m['engagement_time_change_rel']:.5f}", f"{m['clonk_max_change_rel']:.5f}"]

    report.write_csv(out / "robustness.csv", CSV_HEADER,
                     [[r["perturbation"], r["description"], "+" if r["chamfer"] > 0 else "-", f"{p_eq:.6g}"]
                      + cells(r["optimum"]) + cells(r["constant"]) + [f"{r['clonk_ratio']:.5f}",
                                                                       str(r["optimum_dominates"]).lower()]
                      for r in rows])
    title = f"Robustness, {p.name} ({VARIANT})" + (" (quick)" if quick else "")
    _plot(rows, out / "robustness.png", title)

    verdict = _verdict(rows, p_eq)
    table = [[r["perturbation"], r["description"],
              f"{1e3 * r['optimum']['engagement_time_s']:.2f} ({_pct(r['optimum']['engagement_time_change_rel'])})",
              f"{r['optimum']['clonk_max_rad_s']:.4g} ({_pct(r['optimum']['clonk_max_change_rel'])})",
              f"{1e3 * r['constant']['engagement_time_s']:.2f} ({_pct(r['constant']['engagement_time_change_rel'])})",
              f"{r['constant']['clonk_max_rad_s']:.4g} ({_pct(r['constant']['clonk_max_change_rel'])})",
              f"{r['clonk_ratio']:.3f}", "yes" if r["optimum_dominates"] else "no"] for r in rows]
    source = (f"the verified point of [{front.name}]({front}) closest to constant {reference_pa / 1e6:g} MPa's "
              f"{1e3 * ref['engagement_time_s']:.2f} ms" if front_point is not None else "given directly")
    md = [f"# {title}\n\n",
          f"Shaped optimum: `{optimum}` ({source}). Constant pressure of equal nominal engagement time: "
          f"{p_eq / 1e6:.4f} MPa, by bisection over {len(eq['trials'])} runs "
          f"(engagement time {_pct(eq['time_mismatch_rel'])} from the optimum's, tolerance {100 * TIME_RTOL:g}%). "
          f"Solver rtol {opts.rtol:g} / atol {opts.atol:g}. Changes in brackets are relative to each profile's "
          "own nominal run. The optimum dominates when it is no slower and strictly quieter, or no louder "
          "and strictly faster.\n\n",
          report.markdown_table(["perturbation", "what changed", "optimum engagement [ms]", "optimum clonk [rad/s]",
                                 "constant engagement [ms]", "constant clonk [rad/s]", "clonk ratio opt/const",
                                 "optimum dominates"], table),
          f"\n{verdict}\n\n![plane](robustness.png)\n\nData: [robustness.csv](robustness.csv)\n"]
    (out / "robustness.md").write_text("".join(md))
    return {"model": p.name, "variant": VARIANT, "quick": quick, "options": E.options_dict(opts),
            "optimum": {"profile": str(optimum), "front": None if front_point is None else str(front),
                        "front_point": front_point},
            "reference_constant": {"pressure_pa": reference_pa, **ref},
            "equal_time_constant": {"pressure_pa": p_eq, "time_mismatch_rel": eq["time_mismatch_rel"],
                                    "converged": eq["converged"], "time_rtol": TIME_RTOL,
                                    "trials": [{"pressure_pa": a, "engagement_time_s": b} for a, b in eq["trials"]]},
            "perturbations": rows, "dominated": sum(r["optimum_dominates"] for r in rows), "count": len(rows),
            "verdict": verdict}
