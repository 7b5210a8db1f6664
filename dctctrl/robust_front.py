"""The outputs of a robust design (``dctctrl optimize --design backlash-damped``): the front, verified.

:func:`dctctrl.ocp.robust.front` designs one command at each constant's engagement-time
bound on the design scenarios; this module judges every design on the verification
sample, which the design never saw (members ``0 .. n-1`` of the distribution's seed),
and writes:

* ``front.json`` -- the JSON contract of ``dctctrl optimize --design ... --json``: the
  design's settings (model, distribution, scenarios, risk measure, family) and, for
  each point, its parameters, its design-set figures and, per evaluation of the
  verification sample, its clonk and engagement-time statistics beside those of the
  constant whose bound it was designed to (``dominates``: quieter in mean clonk and no
  slower at the time quantile) and the share of members in which it is quieter than
  the constant of equal nominal engagement time;
* ``front.csv`` -- the same figures, one row per point and evaluation;
* ``history.csv`` -- the search, one row per point and generation; ``evaluations.csv`` -- every
  command it ran, with its parameters and design-set figures;
* ``profiles/<name>.toml`` -- every design, loadable by ``dctctrl simulate --profile``;
* ``front.png`` -- mean clonk against the time quantile over the verification sample,
  designs beside constants, one panel per evaluation;
* ``report.md``; ``verification/`` -- the verification study (``dctctrl spread``'s outputs), and
  ``verification/runs.csv``, every run's member, engagement time and clonk.

Units: SI (s, Pa, rad/s) in the files; the report and figure show ms and MPa.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl import profiles, report, spread, sweep
from dctctrl.errors import InputError
from dctctrl.optimize import model_digest

FRONT_HEADER = ["name", "schedule", "at_constant_pa", "design_max_time_s", "evaluation", "members_ok",
                "clonk_mean_rad_s", "clonk_sem_rad_s", "clonk_p90_rad_s", "time_mean_s", "time_p90_s",
                "constant_clonk_mean_rad_s", "constant_clonk_p90_rad_s", "constant_time_p90_s", "mean_ratio",
                "p90_ratio", "dominates", "equal_time_constant", "beats_equal_time_share", "profile"]
HISTORY_HEADER = ["name", "generation", "evaluations", "best_merit", "best_risk_rad_s", "best_time_quantile_s",
                  "sigma"]


def point_name(point) -> str:
    """``robust_<P>MPa``: the design at constant ``P``'s engagement-time bound, or with its schedule kind
    appended for the time-scheduled family."""
    suffix = "" if point.design.family.kind == "event" else f"_{point.design.family.kind}"
    return f"robust_{point.pressure_pa / 1e6:g}MPa{suffix}"


def verify(p, points, distribution, out: Path, n: int = spread.DEFAULT_N, seed: int = spread.DEFAULT_SEED,
           evaluations=("backlash-damped", "no-backlash"), workers: int | None = None, scheduler: str | None = None,
           compiled: bool = False, progress: bool | None = None) -> tuple[spread.Plan, list[dict], dict]:
    """Run every design and its constant on the verification sample into ``out`` (a spread study).

    Returns the plan, the runs' rows and the study's summary. Each design is set against
    the constant of equal nominal engagement time there (the spread's ``equal-time``
    baseline), and its own constant runs beside it.
    """
    named = [(point_name(pt), pt.design.profile) for pt in points]
    named += [(spread.constant_label(pt.pressure_pa), profiles.constant(pt.pressure_pa))
              for pt in {pt.pressure_pa: pt for pt in points}.values()]
    plan = spread.make_plan(p, named, distribution, n=n, seed=seed, evaluations=evaluations, compiled=compiled)
    summary = spread.run(plan, out, workers=workers, scheduler=scheduler, progress=progress)
    ids = {c.case_id for c in plan.cases()}
    rows = [r for r in sweep.read_rows(Path(out) / spread.SPREAD_CSV)[1] if r.get("case_id") in ids]
    return plan, rows, summary


def _figures(stats: dict, profile: str, evaluation: str) -> dict:
    return next(s for s in stats if s["profile"] == profile and s["evaluation"] == evaluation)


def verification_figures(points, plan: spread.Plan, rows: list[dict], summary: dict) -> list[dict]:
    """Per design and evaluation: its statistics beside its constant's (see the module docstring)."""
    stats = summary["statistics"]
    out = []
    for pt in points:
        name, const = point_name(pt), spread.constant_label(pt.pressure_pa)
        per = {}
        for ev in plan.evaluations:
            mine, theirs = _figures(stats, name, ev), _figures(stats, const, ev)
            c, t = mine["clonk_max_rad_s"], mine["engagement_time_s"]
            cc, ct = theirs["clonk_max_rad_s"], theirs["engagement_time_s"]
            ok = c["mean"] is not None and cc["mean"] is not None
            per[ev] = {
                "members_ok": mine["ok"], "clonk_mean_rad_s": c["mean"], "clonk_sem_rad_s": c["sem"],
                "clonk_p90_rad_s": c["p90"], "time_mean_s": t["mean"], "time_p90_s": t["p90"],
                "constant_clonk_mean_rad_s": cc["mean"], "constant_clonk_p90_rad_s": cc["p90"],
                "constant_time_p90_s": ct["p90"],
                "mean_ratio": c["mean"] / cc["mean"] if ok else None,
                "p90_ratio": c["p90"] / cc["p90"] if ok else None,
                "dominates": bool(ok and c["mean"] < cc["mean"] and t["p90"] <= ct["p90"]),
                "equal_time_constant": mine["baseline"], "beats_equal_time_share": mine["beats_baseline_share"],
            }
        out.append(per)
    return out


def summary(p, points, plan: spread.Plan, figures: list[dict], settings: dict) -> dict:
    """The ``--json`` object (profile paths relative to the folder)."""
    front = []
    for pt, per in zip(points, figures):
        d = pt.design
        front.append({
            "name": point_name(pt), "schedule": d.family.kind, "at_constant_pa": pt.pressure_pa,
            "design_max_time_s": pt.max_time_s, "profile": f"profiles/{point_name(pt)}.toml",
            "theta": d.family.as_dict(d.best.theta), "feasible_on_design_set": d.feasible,
            "design": {"risk_rad_s": d.best.risk, "clonk_mean_rad_s": float(np.mean(d.best.clonk)),
                       "time_quantile_s": d.best.time_quantile_s, "constant_risk_rad_s": pt.constant.risk,
                       "constant_clonk_mean_rad_s": float(np.mean(pt.constant.clonk)),
                       "start_risk_rad_s": d.start.risk, "evaluations": d.evaluations, "runs": d.runs,
                       "wall_s": d.wall_s, "simulation_wall_s": d.simulation_wall_s},
            "verification": per,
        })
    return {"model": p.name, "model_sha256": model_digest(p), "variant": settings["evaluation"],
            "kind": "robust", **settings,
            "verification_sample": {"n": len(plan.members), "seed": plan.seed, "first": plan.members[0].index,
                                    "evaluations": list(plan.evaluations)},
            "front": front}


RUNS_HEADER = ["label", "evaluation", "member", "chamfer", "engagement_time_s", "clonk_max_rad_s", "status"]


def write(p, points, plan: spread.Plan, figures: list[dict], settings: dict, tmp: Path, rows=()) -> dict:
    """Every output but ``verification/`` (already in ``tmp``) into ``tmp``; returns the summary.

    ``rows`` (the verification's runs) also go to ``verification/runs.csv``: each run's member,
    engagement time and clonk, the figures every statistic is computed from, in a file small
    enough to ship beside the front.
    """
    data = summary(p, points, plan, figures, settings)
    if rows:
        report.write_csv(tmp / "verification" / "runs.csv", RUNS_HEADER, [[r[k] for k in RUNS_HEADER] for r in rows])
    (tmp / "profiles").mkdir(exist_ok=True)
    for pt, row in zip(points, data["front"]):
        d, v = pt.design, row["verification"]
        lines = [f"# Robust line-pressure command of {p.name}, written by dctctrl optimize --design "
                 f"{settings['evaluation']}.",
                 f"# {d.family.kind}-scheduled; designed on members {settings['scenarios']['first']}.."
                 f"{settings['scenarios']['first'] + settings['scenarios']['n'] - 1} of {settings['distribution']} "
                 f"(seed {settings['scenarios']['seed']}) to minimise {settings['risk']} of the clonk",
                 f"# with the {settings['time_quantile']:g} quantile of the engagement time <= "
                 f"{pt.max_time_s * 1e3:.3f} ms (constant {pt.pressure_pa / 1e6:g} MPa's on those members).",
                 "# Parameters: " + ", ".join(f"{k} = {val:.6g}" for k, val in row["theta"].items())]
        for ev, f in v.items():
            lines.append(f"# Verification sample ({len(plan.members)} members), {ev}: clonk mean "
                         f"{f['clonk_mean_rad_s']:.4f} rad/s, p90 {f['clonk_p90_rad_s']:.4f}; time p90 "
                         f"{f['time_p90_s'] * 1e3:.2f} ms; constant {pt.pressure_pa / 1e6:g} MPa "
                         f"{f['constant_clonk_mean_rad_s']:.4f} / {f['constant_clonk_p90_rad_s']:.4f} rad/s, "
                         f"{f['constant_time_p90_s'] * 1e3:.2f} ms")
        lines.append(f"# model sha256 {data['model_sha256']}")
        (tmp / row["profile"]).write_text("\n".join(lines) + "\n" + d.profile.to_toml())
    csv_rows = []
    for row in data["front"]:
        for ev, f in row["verification"].items():
            csv_rows.append([row["name"], row["schedule"], row["at_constant_pa"], row["design_max_time_s"], ev,
                             *[f[k] for k in ("members_ok", "clonk_mean_rad_s", "clonk_sem_rad_s",
                                              "clonk_p90_rad_s", "time_mean_s", "time_p90_s",
                                              "constant_clonk_mean_rad_s", "constant_clonk_p90_rad_s",
                                              "constant_time_p90_s", "mean_ratio", "p90_ratio", "dominates",
                                              "equal_time_constant", "beats_equal_time_share")], row["profile"]])
    report.write_csv(tmp / "front.csv", FRONT_HEADER, csv_rows)
    report.write_csv(tmp / "history.csv", HISTORY_HEADER,
                     [[point_name(pt), *[h[k] for k in HISTORY_HEADER[1:]]] for pt in points
                      for h in pt.design.history])
    kinds = {pt.design.family.kind for pt in points}
    names = (points[0].design.family.names if len(kinds) == 1
             else [f"theta_{k + 1}" for k in range(points[0].design.family.dim)]) if points else []
    report.write_csv(tmp / "evaluations.csv", ["name", "evaluation", *names, "merit", "risk_rad_s",
                                               "clonk_mean_rad_s", "time_quantile_s", "failed"],
                     [[point_name(pt), k, *ev.theta, ev.merit, ev.risk,
                       float(np.mean(ev.clonk)) if not ev.failed else "", ev.time_quantile_s, ev.failed]
                      for pt in points for k, ev in enumerate(pt.design.evaluated)])
    report.write_json(tmp / "front.json", data)
    plot_front(data, tmp / "front.png")
    (tmp / "report.md").write_text(markdown(data))
    return data


def plot_front(data: dict, path: Path | None = None):
    """Mean clonk against the time quantile over the verification sample: designs and their constants."""
    evs = data["verification_sample"]["evaluations"]
    fig, axes = plt.subplots(1, len(evs), figsize=(5.5 * len(evs), 4.2), squeeze=False)
    for ax, ev in zip(axes[0], evs):
        for kind, marker, color in (("event", "*", "C3"), ("time", "D", "C2")):
            pts = [r for r in data["front"] if r["schedule"] == kind]
            if pts:
                f = [r["verification"][ev] for r in pts]
                ax.errorbar([1e3 * x["time_p90_s"] for x in f], [x["clonk_mean_rad_s"] for x in f],
                            yerr=[x["clonk_sem_rad_s"] or 0 for x in f], marker=marker, color=color, ls="none",
                            ms=9, capsize=2, label=f"robust, {kind}-scheduled")
        seen = {}
        for r in data["front"]:
            seen[r["at_constant_pa"]] = r["verification"][ev]
        xs = sorted(seen)
        ax.plot([1e3 * seen[x]["constant_time_p90_s"] for x in xs], [seen[x]["constant_clonk_mean_rad_s"] for x in xs],
                "o-", color="C0", label="constant pressure")
        for x in xs:
            ax.annotate(f"{x / 1e6:g} MPa", (1e3 * seen[x]["constant_time_p90_s"], seen[x]["constant_clonk_mean_rad_s"]),
                        textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_xlabel("engagement time, 90th percentile over the sample [ms]")
        ax.set_ylabel("clonk, mean over the sample [rad/s]")
        ax.set_title(f"{data['model']}: {ev}, {data['verification_sample']['n']} members", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return report.finish(fig, path)


def _f(v, spec=".3f", scale=1.0):
    return "-" if v is None else format(v * scale, spec)


def markdown(data: dict) -> str:
    s = data["scenarios"]
    head = (f"# Robust design: {data['model']}\n\nDesigned on the {data['evaluation']} model, members {s['first']}.."
            f"{s['first'] + s['n'] - 1} of `{data['distribution']}` (seed {s['seed']}): minimum {data['risk']} of "
            f"the clonk with the {data['time_quantile']:g} quantile of the engagement time within each constant's "
            f"on those members. Verified on members {data['verification_sample']['first']}.."
            f"{data['verification_sample']['first'] + data['verification_sample']['n'] - 1}, which the design "
            "never saw.\n\n")
    rows = []
    for r in data["front"]:
        for ev, f in r["verification"].items():
            rows.append([r["name"], ev, _f(f["clonk_mean_rad_s"]), _f(f["clonk_p90_rad_s"]),
                         _f(f["time_p90_s"], ".1f", 1e3), _f(f["constant_clonk_mean_rad_s"]),
                         _f(f["constant_clonk_p90_rad_s"]), _f(f["constant_time_p90_s"], ".1f", 1e3),
                         _f(f["mean_ratio"], ".2f"), _f(f["p90_ratio"], ".2f"), "yes" if f["dominates"] else "no",
                         f"{_f(f['beats_equal_time_share'], '.0%', 1.0)} vs {f['equal_time_constant']}"])
    table = report.markdown_table(["design", "evaluation", "clonk mean", "p90", "time p90 [ms]", "constant mean",
                                   "constant p90", "constant time p90 [ms]", "mean ratio", "p90 ratio",
                                   "dominates", "quieter than equal-time constant"], rows)
    solves = report.markdown_table(["design", "evaluations", "runs", "wall [s]", "of which simulation [s]"],
                                   [[r["name"], r["design"]["evaluations"], r["design"]["runs"],
                                     f"{r['design']['wall_s']:.0f}", f"{r['design']['simulation_wall_s']:.0f}"]
                                    for r in data["front"]])
    return head + table + "\n![front](front.png)\n\n## The searches\n\n" + solves + "\nParameters: `front.json`; " \
        "the search per generation: `history.csv`, every command it ran: `evaluations.csv`; every verification " \
        "run: `verification/runs.csv` (member, engagement time, clonk; `verification/spread.csv` has every column).\n"


def read(path: Path) -> dict:
    """A saved robust ``front.json`` (as :func:`write` wrote it), checked.

    Raises
    ------
    InputError
        Not readable JSON, or not a robust front: one line naming the file and the field.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(data, dict) or data.get("kind") != "robust" or not isinstance(data.get("front"), list):
        raise InputError(f"{path}: not a robust front (kind = 'robust' and a 'front' list of designs)")
    for key in ("model", "model_sha256", "risk", "evaluation", "time_quantile", "scenarios", "verification_sample"):
        if key not in data:
            raise InputError(f"{path}: missing '{key}'")
    for i, row in enumerate(data["front"]):
        for key in ("name", "profile", "verification"):
            if not isinstance(row, dict) or key not in row:
                raise InputError(f"{path}: front[{i}].{key}: missing")
    return data
