"""Robustness of the shaped optimum: does it still beat the constant pressure of equal time off-nominal?

Run: ``dctctrl run robustness [--quick]``. Two line-pressure
profiles are re-evaluated on the no-backlash model at perturbed parameters:

* **the shaped optimum**: by default the point of the saved front
  ``controllers/optimal/<model>/front.json`` (``dctctrl optimize``'s JSON, its
  profile TOML beside it) that is verified and whose engagement time is closest
  to that of constant :data:`REFERENCE_PRESSURE_PA` (simulated here, not read
  from anywhere); :func:`run` also takes a profile TOML directly;
* **the constant pressure of equal engagement time**: found by bisection on the
  constant pressure until its nominal engagement time is within :data:`TIME_RTOL`
  of the optimum's nominal one (engagement time falls with pressure over
  1..12 MPa, but not continuously: where the sleeve grazes the trap position in
  dog indexing, a change of pressure of a fraction of a pascal moves the
  engagement time by several percent). When the target time falls inside such
  a jump, no constant pressure has it; the bisection then closes on the jump
  and both sides, ``constant-below`` (slower) and ``constant-above`` (faster),
  are compared. The pressure(s) are then held fixed at every perturbation.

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
from dctctrl.ocp import TIME_RTOL, Bisection, bisect_pressure, dominates
from dctctrl.optimize import point_profile, read_front

#: The optimum is a no-backlash result (its clonk is the Gramian's), so it is judged on that model.
VARIANT = "no-backlash"
#: Saved fronts, one folder per model: ``<OPTIMAL_DIR>/<model>/front.json``.
OPTIMAL_DIR = package_dir("dctctrl.controllers") / "optimal"
#: The constant pressure whose engagement time picks the front point [Pa] (the optimiser benchmark's).
REFERENCE_PRESSURE_PA = 5e6
#: Lower end of the bisection bracket [Pa]; the upper end is the model's ``actuator.p_max``.
#: 1 MPa engages in about 0.12 s, well inside ``Options.t_max``.
BRACKET_LOW_PA = 1e6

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


def _evaluate(sim: Simulator, chamfer: int, profile: Profile | None = None) -> dict:
    """The three measures this study reports, SI units (``second_bump_ratio`` may be None)."""
    m = engagement_measures(sim.run(chamfer, profile=profile))
    return {"engagement_time_s": m.engagement_time_s, "clonk_max_rad_s": m.clonk_max_rad_s,
            "second_bump_ratio": m.second_bump_ratio}


def equal_time_constants(sim: Simulator, target_s: float, chamfer: int = +1, rtol: float = TIME_RTOL,
                         low_pa: float = BRACKET_LOW_PA, high_pa: float | None = None) -> tuple[Bisection, dict]:
    """The constant pressure(s) of engagement time ``target_s`` on ``sim`` (built for a constant profile).

    Parameters
    ----------
    sim : Simulator
        Built for a :class:`dctctrl.profiles.Constant` profile; every trial runs on it.
    target_s : float
        The engagement time to match [s].
    chamfer : int
        Dog-chamfer alignment of the trials.
    rtol : float
        Tolerance on the engagement time [-] (:func:`bisect_pressure`).
    low_pa, high_pa : float
        The bracket [Pa]; ``high_pa`` defaults to the model's ``actuator.p_max``.

    Returns
    -------
    (Bisection, dict)
        The bisection, and ``{name: (pressure_pa, measures)}``: ``{"constant": ...}`` when it
        converged; otherwise both sides of the jump, ``"constant-below"`` (the slower
        side) and ``"constant-above"`` (the faster side), since no constant pressure
        has the target time.
    """
    high_pa = sim.params.actuator.p_max if high_pa is None else high_pa
    measured = {}

    def time_at(p_pa):
        measured[p_pa] = _evaluate(sim, chamfer, profiles.constant(p_pa))
        return measured[p_pa]["engagement_time_s"]

    b = bisect_pressure(time_at, target_s, low_pa, high_pa, rtol)
    if b.converged:
        return b, {"constant": (b.best[0], measured[b.best[0]])}
    return b, {"constant-below": (b.low[0], measured[b.low[0]]), "constant-above": (b.high[0], measured[b.high[0]])}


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
    data = read_front(front_path, p)
    if data.get("variant") != VARIANT:
        raise InputError(f"{front_path}: variant = {data.get('variant')!r}, expected {VARIANT!r}")
    for i, point in enumerate(data["front"]):
        t = point.get("engagement_time_s")
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise InputError(f"{front_path}: front[{i}].engagement_time_s: missing or not a finite number of seconds")
    verified = [point for point in data["front"] if point["verified"]]
    if not verified:
        raise InputError(f"{front_path}: no verified point in the front")
    point = min(verified, key=lambda q: abs(q["engagement_time_s"] - reference_time_s))
    return point_profile(front_path, point), point


def _rel(x: float, x0: float) -> float:
    return (x - x0) / x0


def _pct(x: float) -> str:
    return f"{100 * x:+.2f}%"


def _jump_sentence(b: Bisection, target_s: float) -> str:
    """Why there are two constants: the engagement time jumps across the target (empty when converged)."""
    if b.converged:
        return ""
    return (f"No constant pressure engages within {100 * TIME_RTOL:g}% of the optimum's {1e3 * target_s:.3f} ms: "
            f"bisection closed on a jump of the constant-pressure engagement time from {1e3 * b.low[1]:.3f} ms "
            f"to {1e3 * b.high[1]:.3f} ms within {b.high[0] - b.low[0]:.2g} Pa of {b.low[0] / 1e6:.6f} MPa, so "
            "both sides of the jump are compared. ")


def _verdict(rows: list[dict], names: list[str]) -> str:
    """The verdict from the rows: domination count per constant, exceptions and the largest moves."""
    parts = []
    for name in names:
        sel = [r for r in rows if r["constant_name"] == name]
        n, won = len(sel), sum(r["optimum_dominates"] for r in sel)
        const = f"{name} ({sel[0]['constant_pressure_pa'] / 1e6:.6g} MPa)"
        if won == n:
            text = f"The shaped optimum dominates {const} at all {n} parameter sets"
        else:
            lost = ", ".join(f"{r['perturbation']} (optimum {1e3 * r['optimum']['engagement_time_s']:.2f} ms / "
                             f"{r['optimum']['clonk_max_rad_s']:.4g} rad/s against "
                             f"{1e3 * r['constant']['engagement_time_s']:.2f} ms / "
                             f"{r['constant']['clonk_max_rad_s']:.4g} rad/s)"
                             for r in sel if not r["optimum_dominates"])
            text = f"The shaped optimum dominates {const} at {won} of {n} parameter sets; not at {lost}"
        ratios = [r["clonk_ratio"] for r in sel]
        parts.append(text + f"; its clonk is {min(ratios):.3f} to {max(ratios):.3f} times the constant's "
                     f"(nominal {sel[0]['clonk_ratio']:.3f}).")
    off = [r for r in rows if r["perturbation"] != NOMINAL.name]
    if off:
        moves = []
        for who, name in [("optimum", names[0])] + [("constant", n) for n in names]:
            sel = [r for r in off if r["constant_name"] == name]
            label = "the optimum" if who == "optimum" else name
            for q, what in (("engagement_time", "engagement time"), ("clonk_max", "clonk")):
                worst = max(sel, key=lambda r: abs(r[who][f"{q}_change_rel"]))
                moves.append(f"{what} of {label} {_pct(worst[who][f'{q}_change_rel'])} ({worst['perturbation']})")
        parts.append("Largest moves from nominal: " + "; ".join(moves) + ".")
    return " ".join(parts)


MARKERS = {"nominal": "o", "friction-20%": "v", "friction+20%": "^", "chamfer-": "s",
           "viscosity-30%": "<", "viscosity+30%": ">"}


def _plot(rows: list[dict], names: list[str], path: Path, title: str) -> None:
    """Engagement time against clonk: each profile's nominal point joined to its perturbed ones."""
    fig, ax = plt.subplots(figsize=(10, 5.5))
    series = [("optimum", names[0], "C0", "shaped optimum")]
    pressure_pa = {r["constant_name"]: r["constant_pressure_pa"] for r in rows}
    series += [("constant", n, f"C{i + 1}", f"{n} {pressure_pa[n] / 1e6:.6g} MPa") for i, n in enumerate(names)]
    handles = []
    for who, name, color, label in series:
        sel = [r for r in rows if r["constant_name"] == name]
        nominal = next(r for r in sel if r["perturbation"] == NOMINAL.name)
        t0, c0 = 1e3 * nominal[who]["engagement_time_s"], nominal[who]["clonk_max_rad_s"]
        for r in sel:
            t, c = 1e3 * r[who]["engagement_time_s"], r[who]["clonk_max_rad_s"]
            if r is not nominal:
                ax.plot([t0, t], [c0, c], color=color, lw=0.8, alpha=0.6)
            ax.plot(t, c, ls="none", marker=MARKERS.get(r["perturbation"], "x"), color=color,
                    ms=9 if r is nominal else 7, mfc=color if r is nominal else "none")
        handles.append(Line2D([], [], color=color, marker="o", label=label))
    perts = list(dict.fromkeys(r["perturbation"] for r in rows))
    handles += [Line2D([], [], color="0.3", ls="none", marker=MARKERS.get(n, "x"),
                       mfc="0.3" if n == NOMINAL.name else "none", label=n) for n in perts]
    # outside the axes: the perturbed points spread over the whole plane
    ax.legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.set(xlabel="engagement time [ms]", ylabel="clonk max [rad/s]", title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


CSV_HEADER = (["perturbation", "description", "chamfer", "constant", "constant_pressure [Pa]"]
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
        JSON-able summary: the optimum's source, the constant(s) and the bisection, one
        entry per (perturbation, constant), the domination counts and the verdict.
    """
    p = params.reference()
    opts: Options = E.QUICK_OPTIONS if quick else E.FULL_OPTIONS
    perts = QUICK_PERTURBATIONS if quick else PERTURBATIONS
    E.log(f"robustness: {len(perts)} parameter sets, {VARIANT}, rtol {opts.rtol:g}")

    # one simulator per (parameter set, profile shape); a constant's runs any constant pressure
    sims: dict = {}

    def simulator(pert: Perturbation, kind: str, profile: Profile) -> Simulator:
        k = (pert.key(), kind)
        if k not in sims:
            sims[k] = Simulator(pert.apply(p), profile, VARIANT, opts)
        return sims[k]

    reference_pa = REFERENCE_PRESSURE_PA
    ref = _evaluate(simulator(NOMINAL, "constant", profiles.constant(reference_pa)), NOMINAL.chamfer,
                    profiles.constant(reference_pa))
    E.log(f"  constant {reference_pa / 1e6:g} MPa: {1e3 * ref['engagement_time_s']:.3f} ms")
    front_point = None
    if optimum is None:
        front = OPTIMAL_DIR / p.name / "front.json" if front is None else Path(front)
        optimum, front_point = front_optimum(p, front, ref["engagement_time_s"])
    optimum = Path(optimum)
    opt_profile = profiles.load_profile(optimum)

    opt_nominal = _evaluate(simulator(NOMINAL, "optimum", opt_profile), NOMINAL.chamfer)
    target_s = opt_nominal["engagement_time_s"]
    E.log(f"  optimum {optimum.name}: {1e3 * target_s:.3f} ms, clonk {opt_nominal['clonk_max_rad_s']:.4g} rad/s")
    bis, constants = equal_time_constants(simulator(NOMINAL, "constant", profiles.constant(reference_pa)),
                                          target_s, NOMINAL.chamfer)
    jump = _jump_sentence(bis, target_s)
    for name, (p_pa, m) in constants.items():
        E.log(f"  {name}: {p_pa / 1e6:.6f} MPa after {len(bis.trials)} runs, engagement "
              f"{1e3 * m['engagement_time_s']:.3f} ms ({_pct(_rel(m['engagement_time_s'], target_s))})")
    if jump:
        E.log("  " + jump)
    names = list(constants)

    rows = []
    for pert in perts:
        o = opt_nominal if pert is NOMINAL else _evaluate(simulator(pert, "optimum", opt_profile), pert.chamfer)
        for name, (p_pa, m_nominal) in constants.items():
            const = profiles.constant(p_pa)
            c = m_nominal if pert is NOMINAL else _evaluate(simulator(pert, "constant", const), pert.chamfer, const)
            rows.append({"perturbation": pert.name, "description": pert.description, "factors": dict(pert.factors),
                         "chamfer": pert.chamfer, "constant_name": name, "constant_pressure_pa": p_pa,
                         "optimum": dict(o), "constant": dict(c)})
    for r in rows:
        nominal = next(q for q in rows
                       if q["perturbation"] == NOMINAL.name and q["constant_name"] == r["constant_name"])
        for who in ("optimum", "constant"):
            m, m0 = r[who], nominal[who]
            m["engagement_time_change_rel"] = _rel(m["engagement_time_s"], m0["engagement_time_s"])
            m["clonk_max_change_rel"] = _rel(m["clonk_max_rad_s"], m0["clonk_max_rad_s"])
        r["clonk_ratio"] = r["optimum"]["clonk_max_rad_s"] / r["constant"]["clonk_max_rad_s"]
        r["optimum_dominates"] = dominates(r["optimum"]["engagement_time_s"], r["optimum"]["clonk_max_rad_s"],
                                           r["constant"]["engagement_time_s"], r["constant"]["clonk_max_rad_s"])
        E.log(f"  {r['perturbation']}: optimum {1e3 * r['optimum']['engagement_time_s']:.3f} ms / "
              f"{r['optimum']['clonk_max_rad_s']:.4g} rad/s, {r['constant_name']} "
              f"{1e3 * r['constant']['engagement_time_s']:.3f} ms / {r['constant']['clonk_max_rad_s']:.4g} rad/s, "
              f"optimum dominates: {r['optimum_dominates']}")

    def cells(m):
        return [f"{1e3 * m['engagement_time_s']:.4f}", f"{m['clonk_max_rad_s']:.5g}", E.fmt(m["second_bump_ratio"]),
                f"{m['engagement_time_change_rel']:.5f}", f"{m['clonk_max_change_rel']:.5f}"]

    report.write_csv(out / "robustness.csv", CSV_HEADER,
                     [[r["perturbation"], r["description"], "+" if r["chamfer"] > 0 else "-", r["constant_name"],
                       f"{r['constant_pressure_pa']:.10g}"] + cells(r["optimum"]) + cells(r["constant"])
                      + [f"{r['clonk_ratio']:.5f}", str(r["optimum_dominates"]).lower()] for r in rows])
    title = f"Robustness, {p.name} ({VARIANT})" + (" (quick)" if quick else "")
    _plot(rows, names, out / "robustness.png", title)

    verdict = _verdict(rows, names)
    table = [[r["perturbation"], r["description"],
              f"{1e3 * r['optimum']['engagement_time_s']:.2f} ({_pct(r['optimum']['engagement_time_change_rel'])})",
              f"{r['optimum']['clonk_max_rad_s']:.4g} ({_pct(r['optimum']['clonk_max_change_rel'])})",
              r["constant_name"],
              f"{1e3 * r['constant']['engagement_time_s']:.2f} ({_pct(r['constant']['engagement_time_change_rel'])})",
              f"{r['constant']['clonk_max_rad_s']:.4g} ({_pct(r['constant']['clonk_max_change_rel'])})",
              f"{r['clonk_ratio']:.3f}", "yes" if r["optimum_dominates"] else "no"] for r in rows]
    source = (f"the verified point of [{front.name}]({front}) closest to constant {reference_pa / 1e6:g} MPa's "
              f"{1e3 * ref['engagement_time_s']:.2f} ms" if front_point is not None else "given directly")
    consts = ", ".join(f"{n} {p_pa:.10g} Pa ({1e3 * m['engagement_time_s']:.3f} ms, "
                       f"{_pct(_rel(m['engagement_time_s'], target_s))})" for n, (p_pa, m) in constants.items())
    md = [f"# {title}\n\n",
          f"Shaped optimum: `{optimum}` ({source}); nominal engagement {1e3 * target_s:.3f} ms. Constant pressure "
          f"of equal nominal engagement time, by bisection over {len(bis.trials)} runs to "
          f"{100 * TIME_RTOL:g}%: {consts}. {jump}"
          f"Solver rtol {opts.rtol:g} / atol {opts.atol:g}. Changes in brackets are relative to each profile's "
          "own nominal run. The optimum dominates when it is no slower and strictly quieter, or no louder "
          "and strictly faster.\n\n",
          report.markdown_table(["perturbation", "what changed", "optimum engagement [ms]", "optimum clonk [rad/s]",
                                 "constant", "constant engagement [ms]", "constant clonk [rad/s]",
                                 "clonk ratio opt/const", "optimum dominates"], table),
          f"\n{verdict}\n\n![plane](robustness.png)\n\nData: [robustness.csv](robustness.csv)\n"]
    (out / "robustness.md").write_text("".join(md))
    return {"model": p.name, "variant": VARIANT, "quick": quick, "options": E.options_dict(opts),
            "optimum": {"profile": str(optimum), "front": None if front_point is None else str(front),
                        "front_point": front_point, "engagement_time_s": target_s},
            "reference_constant": {"pressure_pa": reference_pa, **ref},
            "bisection": {"converged": bis.converged, "time_rtol": TIME_RTOL,
                          "low": {"pressure_pa": bis.low[0], "engagement_time_s": bis.low[1]},
                          "high": {"pressure_pa": bis.high[0], "engagement_time_s": bis.high[1]},
                          "trials": [{"pressure_pa": a, "engagement_time_s": t} for a, t in bis.trials],
                          "note": jump.strip()},
            "constants": {n: {"pressure_pa": p_pa, **m} for n, (p_pa, m) in constants.items()},
            "rows": rows, "dominated": {n: sum(r["optimum_dominates"] for r in rows if r["constant_name"] == n)
                                        for n in names},
            "parameter_sets": len(perts), "verdict": verdict}
