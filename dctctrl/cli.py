"""Command line: ``dctctrl simulate | modes | bode | calibrate | sweep | spread | optimize | compare | bench | run EXPERIMENT``.

The only module that parses arguments, prints and sets exit codes:

* 0 success;
* 2 bad input (parameter file, targets, option) -- one line on stderr;
* 3 a solver failed -- one line saying where and what to try;
* 130 interrupted (Ctrl-C, or SIGTERM);
* 141 stdout was closed early (``dctctrl ... --json | head``): quietly, as a process ended by SIGPIPE.

A results folder is written only where nothing is, into an empty folder, or over
a folder dctctrl wrote itself (:mod:`dctctrl.outdir`); anything else is bad input.
Figures are drawn with matplotlib's Agg backend, selected by :func:`main` (importing
the library leaves the caller's backend alone).

``--json`` prints exactly one JSON object on stdout and nothing else there.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import signal
import sys
import threading
import tomllib
from pathlib import Path

import matplotlib
import numpy as np

from dctctrl import api
from dctctrl import calibrate as cal
from dctctrl import compare, linear, metrics, params, pressure_linear, profiles, report, simulate
from dctctrl.errors import InputError, SolverError
from dctctrl.outdir import check_target
from dctctrl.powertrain import build, propshaft_bodies
from dctctrl.resources import experiment_names

RESULTS_DIR = Path("results")


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line and exit code 2."""

    def error(self, message):
        raise InputError(f"{self.prog}: {message}")


def _load(model: str | None) -> params.PowertrainParams:
    return params.load(params.resolve_model(model))


def _variant(args) -> str:
    return "backlash" if args.backlash else "no-backlash"


def _out(args, default: Path) -> Path:
    """The results folder (``--out`` or ``default``), refused before any work if it holds foreign files."""
    out = Path(args.out) if args.out else default
    check_target(out)
    return out


def _out_dir(args, command: str, p: params.PowertrainParams, variant: str) -> Path:
    return _out(args, RESULTS_DIR / command / f"{p.name}-{variant}")


def _emit(args, summary: dict, text: str) -> None:
    print(json.dumps(summary) if args.json else text)


def cmd_modes(args) -> None:
    p = _load(args.model)
    variant = _variant(args)
    out = _out_dir(args, "modes", p, variant)
    model, op, ma = linear.analyse(p, variant)
    rows = report.mode_rows(ma)
    with report.results_folder(out) as tmp:
        report.write_csv(tmp / "modes.csv", report.MODE_HEADER, rows)
        translational = [c.name for c in model.coordinates if c.kind == "translational"]
        report.plot_mode_shapes(ma, model.body_names, tmp / "mode_shapes.png", translational)
        summary = {**ma.to_json(), "results_dir": str(out)}
        report.write_json(tmp / "summary.json", summary)
        (tmp / "report.md").write_text(
            f"# Damped free vibration: {p.name} ({variant})\n\nParameters: `{p.source}`. "
            f"Rigid-body modes: {ma.rigid_body_modes}. Linearised at engine "
            f"{p.operating_point.engine_speed:g} rad/s, wheel {p.operating_point.vehicle_speed:g} rad/s, "
            "synchronizers engaged, every lash in contact.\n\n"
            + report.markdown_table(["mode", "f [Hz]", "zeta [%]", "dominant (strain energy)",
                                     "dominant (kinetic energy)"], rows)
            + "\n![mode shapes](mode_shapes.png)\n\nData: [modes.csv](modes.csv), [summary.json](summary.json)\n"
        )
    text = (f"{p.name} ({variant}): {ma.rigid_body_modes} rigid-body mode(s), {len(ma.modes)} elastic modes\n"
            + report.markdown_table(["mode", "f [Hz]", "zeta [%]", "dominant", "dominant inertia"], rows)
            + f"results: {out}")
    _emit(args, summary, text)


#: Inputs ``dctctrl bode`` knows, with their unit; the torques come from the engaged powertrain
#: (:func:`dctctrl.linear.linearize`), the line pressure from the blocking stage
#: (:func:`dctctrl.pressure_linear.linearize_blocking`).
BODE_INPUTS = {"T_e": "N m", "T_sync": "N m", "p_L": "Pa"}
BODE_DEFAULT_INPUTS = "T_e,T_sync"


def _bode_inputs(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",")]
    for name in names:
        if name not in BODE_INPUTS:
            raise InputError(f"--input: unknown input {name!r}; give a comma-separated list of "
                             f"{', '.join(BODE_INPUTS)}")
    if len(set(names)) != len(names):
        raise InputError(f"--input: {text!r} names an input twice")
    return names


def cmd_bode(args) -> None:
    inputs = _bode_inputs(args.input)
    p = _load(args.model)
    variant = _variant(args)
    pressure = None
    if "p_L" in inputs:
        pressure = profiles.parse_pressure("2MPa" if args.pressure is None else args.pressure, "--pressure")
        profiles.check_limit(profiles.constant(pressure), p.actuator.p_max, "--pressure")
        if pressure <= 0.0:
            raise InputError("--pressure: 0 Pa engages nothing; the blocking stage needs a line pressure above 0")
    elif args.pressure is not None:
        raise InputError("--pressure sets the blocking-stage operating point of --input p_L; add p_L to --input")
    out = _out_dir(args, "bode", p, variant)
    outputs = [f"omega_{b}" for b in propshaft_bodies(p)]
    f_hz = np.logspace(np.log10(args.fmin), np.log10(args.fmax), args.points)
    resp = {"f_hz": f_hz}
    torques = [i for i in inputs if i != "p_L"]
    if torques:
        resp.update(linear.frequency_response(linear.linearize(build(p, variant), p), torques, outputs, f_hz))
    point = None
    if pressure is not None:
        sys_p = pressure_linear.linearize_blocking(p, variant, pressure)
        resp.update(linear.frequency_response(sys_p, ["p_L"], outputs, f_hz))
        pt = sys_p.blocking_point
        sig = pt.signals()
        point = {"stage": pressure_linear.STAGE, "pressure_pa": pressure, "t_s": pt.t_s,
                 "blocking_window_s": list(pt.blocking_window_s), "slip_rad_s": sig["slip"],
                 "cone_torque_nm": sig["T_cone"], "axial_force_n": sig["F_axial"],
                 "static_cone_torque_gain_nm_per_pa": pressure_linear.static_cone_torque_gain(p)}
    units = {i: BODE_INPUTS[i] for i in inputs}
    what = {"T_e": "engine torque", "T_sync": "synchronizer torque", "p_L": "line pressure"}
    title = (f"{p.name} ({variant}): engine and synchronizer torque to propshaft element speeds"
             if inputs == ["T_e", "T_sync"] else
             f"{p.name} ({variant}): {', '.join(what[i] for i in inputs)} to propshaft element speeds")
    with report.results_folder(out) as tmp:
        report.plot_bode(resp, inputs, outputs, tmp / "bode.png", title, units)
        files = ["bode.png"]
        if args.csv:
            report.write_csv(tmp / "frequency_response.csv", *report.bode_rows(resp, inputs, outputs, units))
            files.append("frequency_response.csv")
        band = (f_hz >= metrics.CLONK_BAND_HZ[0]) & (f_hz <= metrics.CLONK_BAND_HZ[1])
        peaks = {f"{o}/{i}": {"peak_in_clonk_band_hz": float(f_hz[band][np.argmax(np.abs(resp[(o, i)][band]))]),
                              "peak_magnitude": float(np.max(np.abs(resp[(o, i)][band]))),
                              "unit": report.speed_per(units[i])}
                 for i in inputs for o in outputs} if band.any() else {}
        summary = {"model": p.name, "variant": variant, "inputs": inputs, "outputs": outputs,
                   "f_range_hz": [args.fmin, args.fmax], "clonk_band_peaks": peaks, "files": files,
                   "results_dir": str(out)}
        if point is not None:
            summary["operating_point_p_L"] = point
        report.write_json(tmp / "summary.json", summary)
        note = ""
        if point is not None:
            note = (f"The response to the line pressure `p_L` is that of the blocking stage, linearised half-way "
                    f"through the first blocking stage of an engagement at constant {pressure / 1e6:g} MPa "
                    f"(t = {1e3 * point['t_s']:.2f} ms, cone slip {point['slip_rad_s']:.3g} rad/s, cone torque "
                    f"{point['cone_torque_nm']:.3g} N m). Between the gear branch's drag relaxation "
                    "and the first elastic mode the driveline integrates the cone torque (phase near -90 deg); see "
                    "`dctctrl.pressure_linear`.\n\n")
        (tmp / "report.md").write_text(
            f"# Frequency response: {p.name} ({variant})\n\n![bode](bode.png)\n\n" + note
            + report.markdown_table(["path", "peak in 300-5000 Hz [Hz]", "|H|", "unit"],
                                    [[k, f"{v['peak_in_clonk_band_hz']:.0f}", f"{v['peak_magnitude']:.3g}",
                                      v["unit"]] for k, v in peaks.items()])
        )
    _emit(args, summary, f"wrote {', '.join(files)} to {out}")


def cmd_calibrate(args) -> None:
    p = _load(args.model)
    variant = _variant(args)
    out = _out_dir(args, "calibrate", p, variant)
    column = "table1_backlash.csv" if args.backlash else "table1_no_backlash.csv"
    targets_path = Path(args.targets or params.MODELS_DIR / column)
    targets = cal.read_targets(targets_path)
    default_fit = cal.BACKLASH_FIT if args.backlash else cal.DEFAULT_FIT
    fit = [s.strip() for s in args.fit.split(",") if s.strip()] if args.fit else list(default_fit)
    source_text = Path(p.source).read_text(encoding="utf-8")
    ranges = cal.source_ranges(source_text, p.source)
    bounds = cal.fit_bounds(p, fit, ranges)
    keep_arg = args.keep if args.keep is not None else ("table1_no_backlash.csv" if args.backlash else "none")
    keep = []
    if keep_arg != "none":
        keep_path = Path(keep_arg) if Path(keep_arg).exists() else params.MODELS_DIR / keep_arg
        keep = [("no-backlash" if args.backlash else "backlash", cal.read_targets(keep_path), args.keep_tol)]
    loss = args.loss or ("soft_l1" if args.backlash else "linear")
    accuracy = args.accuracy if args.accuracy is not None else (0.05 if args.backlash else 1e-3)
    required = args.required
    if required is not None and not 0 < required <= len(targets):
        raise InputError(f"--required {required}: must be between 1 and the {len(targets)} target modes")
    opts = dict(bounds=bounds, max_nfev=args.max_nfev, loss=loss, keep=keep)
    if args.prior_weight == "auto":
        res, scan = cal.choose_prior_weight(p, targets, fit, variant, accuracy=accuracy, required=required,
                                            keep_accuracy=1e-3, **opts)
        chosen = next((s for s in scan if s["accepted"]), None)
        need = f"{required} of {len(targets)} target frequencies" if required else "every target frequency"
        criterion = (f"largest prior weight of {', '.join(f'{w:.3g}' for w in cal.PRIOR_GRID)} (strongest pull "
                     f"toward the sources first) with {need} within {100 * accuracy:g}%"
                     + (" and every kept target within 0.1%" if keep else "") + ": "
                     + (f"{res.prior_weight:.3g}" if chosen else
                        f"none meets it; {res.prior_weight:.3g} gives the most targets within it"))
    else:
        res = cal.calibrate(p, targets, fit, variant, prior_weight=args.prior_weight, **opts)
        scan = [dict(prior_weight=res.prior_weight, max_abs_deviation=max(abs(r["deviation"]) for r in res.table),
                     within=sum(abs(r["deviation"]) <= accuracy for r in res.table),
                     keep_max_abs_deviation=max((abs(r["deviation"]) for r in res.keep_table), default=0.0),
                     accepted=None)]
        criterion = f"given: --prior-weight {res.prior_weight:g}"
    note = f"dctctrl calibrate vs {targets_path.name}"
    outside = cal.outside_source_notes(res, ranges)
    text = cal.rewrite_toml(source_text, res.final, note, outside)
    bnds = params.bounds(p)
    rows = [[r["target_hz"], f"{r['model_hz']:.2f}", f"{100 * r['deviation']:+.3f}",
             "" if r["target_damping"] is None else f"{100 * r['target_damping']:.3f}",
             f"{100 * r['model_damping']:.3f}"] for r in res.table]
    mode_table = report.markdown_table(["target f [Hz]", "model f [Hz]", "dev [%]", "target zeta [%]",
                                        "model zeta [%]"], rows)

    def source(n):
        r = ranges.get(n)
        return "" if r is None else f"[{r.lo:g}, {r.hi:g}]" + (" may be left" if r.soft else "")

    prows = [[n, f"{res.start[n]:.4g}", f"{res.final[n]:.4g}", bnds[n][2], source(n),
              f"[{res.bounds[n][0]:g}, {res.bounds[n][1]:g}]", "outside source" if n in outside else ""]
             for n in fit]
    summary = {
        "model": p.name, "variant": variant, "targets": str(targets_path), "success": res.success,
        "message": res.message, "evaluations": res.evaluations,
        "max_abs_deviation": max(abs(r["deviation"]) for r in res.table),
        "prior_weight": res.prior_weight, "prior_weight_criterion": criterion, "prior_weight_scan": scan,
        "loss": loss, "modes": res.table, "kept_modes": list(res.keep_table),
        "fit": {n: {"start": res.start[n], "final": res.final[n], "unit": bnds[n][2],
                    "source_range": None if n not in ranges else [ranges[n].lo, ranges[n].hi],
                    "search_bounds": list(res.bounds[n])} for n in fit},
        "outside_source": outside,
        "results_dir": str(out),
    }
    scan_table = report.markdown_table(
        ["prior weight", "largest abs. deviation [%]", f"within {100 * accuracy:g}%", "kept: largest abs. deviation [%]",
         "accepted"],
        [[f"{s['prior_weight']:.3g}", f"{100 * s['max_abs_deviation']:.3f}", f"{s['within']}/{len(targets)}",
          f"{100 * s['keep_max_abs_deviation']:.3f}" if keep else "",
          "" if s["accepted"] is None else ("yes" if s["accepted"] else "no")] for s in scan])
    outside_text = "".join(f"- `{n}`: {t}\n" for n, t in outside.items()) or "none\n"
    with report.results_folder(out) as tmp:
        (tmp / "calibrated.toml").write_text(text)
        report.write_csv(tmp / "modes.csv", ["target_hz", "model_hz", "deviation_pct", "target_zeta_pct",
                                              "model_zeta_pct"], rows)
        report.write_csv(tmp / "parameters.csv", ["parameter", "start", "final", "unit", "source range",
                                                   "search bounds", "note"], prows)
        report.write_json(tmp / "summary.json", summary)
        (tmp / "report.md").write_text(
            f"# Calibration of {p.name} ({variant}) against {targets_path.name}\n\n{res.message}\n\n"
            + mode_table + f"\n## Prior weight\n\n{criterion}\n\n" + scan_table
            + "\n## Parameters\n\n"
            + report.markdown_table(["parameter", "start", "final", "unit", "source range", "search bounds",
                                     "note"], prows)
            + "\n## Outside their source range\n\n" + outside_text
        )
    if args.save_model:
        dest = Path(args.save_model)
        params.from_dict(tomllib.loads(text), source=str(dest))  # never save an invalid file
        tmp_file = dest.with_suffix(dest.suffix + ".tmp")
        tmp_file.write_text(text)
        tmp_file.replace(dest)
    saved = f"\nsaved model: {args.save_model}" if args.save_model else ""
    _emit(args, summary, mode_table + f"prior weight: {criterion}\noutside source: {len(outside)}\n"
          f"{res.message}\nresults: {out}{saved}")


def _profile(args, p):
    if args.pressure is not None and args.profile is not None:
        raise InputError("give either --pressure or --profile, not both")
    if args.profile is not None:
        if not args.profile.strip():
            raise InputError("--profile: empty; give a profile TOML file or a name in controllers/")
        prof = profiles.load_profile(profiles.resolve_profile(args.profile))
    else:  # an empty --pressure is bad input, not the default
        prof = profiles.from_pressure(profiles.parse_pressure("2MPa" if args.pressure is None else args.pressure))
    profiles.check_limit(prof, p.actuator.p_max, prof.source if args.profile else "--pressure")
    return prof


def cmd_simulate(args) -> None:
    p = _load(args.model)
    variant = _variant(args)
    prof = _profile(args, p)
    tag = f"{prof.max_pressure() / 1e6:g}MPa" if prof.kind == "constant" else Path(prof.source).stem
    out = _out(args, RESULTS_DIR / "simulate" / f"{p.name}-{variant}-{tag}")
    res = api.simulate(p, prof, variant=variant, chamfer=args.chamfer, rtol=args.rtol, atol=args.atol,
                       compiled=args.compiled, integrator=args.integrator, neighbours=args.neighbours,
                       progress=lambda line: print(line, file=sys.stderr, flush=True))
    summary = {**res.summary(), "results_dir": str(out)}
    nb = summary.get("neighbours")
    line = f" (over {nb['n']} neighbouring runs {nb['clonk_max_rad_s']['mean']:.4g} +- " \
           f"{nb['clonk_max_rad_s']['std']:.2g} rad/s)" if nb else ""
    with report.results_folder(out) as tmp:
        res.write(tmp, summary, ("npz", *args.format))
    _emit(args, summary, f"{p.name} ({variant}), {prof.describe()}: engagement {1e3 * res.engagement_time_s:.2f} ms, "
                         f"clonk max {summary['clonk']['max_rad_s']:.4g} rad/s{line}; results: {out}")


def cmd_bench(args) -> None:
    from dctctrl import bench

    p = _load(args.model)
    out = _out(args, RESULTS_DIR / "bench" / p.name)
    res = bench.run(p, quick=args.quick, progress=lambda msg: print(msg, file=sys.stderr))
    summary = {**res["summary"], "results_dir": str(out)}
    keys = ["case", "method", "wall_s", "engagement_time_rel", "clonk_rel", "final_state_rel"]
    rows = [[r.get(k, "") if not isinstance(r.get(k), float) else f"{r[k]:.4g}" for k in keys] for r in res["rows"]]
    with report.results_folder(out) as tmp:
        report.write_csv(tmp / "bench.csv", keys, rows)
        report.write_json(tmp / "summary.json", summary)
        (tmp / "report.md").write_text(f"# Simulation benchmark: {p.name}\n\nMeasured in one run on this machine.\n\n"
                                       + report.markdown_table(keys, rows)
                                       + f"\n```json\n{json.dumps(res['summary'], indent=2)}\n```\n")
    _emit(args, summary, report.markdown_table(keys, rows) + f"results: {out}")


def cmd_run(args) -> None:
    """An experiment shipped in ``dctctrl.experiments``, by name only: a path is never executed."""
    known = experiment_names()
    if args.experiment not in known:
        raise InputError(f"dctctrl run: unknown experiment {args.experiment!r}; it takes one of the names "
                         f"{', '.join(known)} (not a path)")
    out = _out(args, RESULTS_DIR / args.experiment)
    module = importlib.import_module(f"dctctrl.experiments.{args.experiment}")
    with report.results_folder(out) as tmp:
        summary = module.run(tmp, quick=args.quick)
        summary["results_dir"] = str(out)
        report.write_json(tmp / "summary.json", summary)
    _emit(args, summary, f"{args.experiment}: results in {out}")


def cmd_sweep(args) -> None:
    """A grid of engagements; Ctrl-C (exit 130) or a dead worker (exit 3) keep the finished runs for a resume."""
    from dctctrl import sweep

    if args.backlash and args.variant is not None:
        raise InputError("give either --backlash or --variant, not both (--backlash is --variant backlash)")
    variant = "backlash" if args.backlash else (args.variant or sweep.DEFAULT_VARIANT)
    grid = sweep.make_grid(args.model, pressure=args.pressure, chamfer=args.chamfer, variant=variant,
                           param=args.param, rtol=args.rtol, atol=args.atol, compiled=args.compiled,
                           profile=args.profile)
    out = Path(args.out) if args.out else RESULTS_DIR / "sweep" / grid.model  # run_sweep checks it
    try:
        summary = sweep.run_sweep(grid, out, workers=args.workers, scheduler=args.scheduler)
    except sweep.SweepStopped as exc:
        print(exc, file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    c = summary["counts"]
    rate = f", {summary['runs_per_second']:.3g} runs/s" if summary["runs_per_second"] else ""
    _emit(args, summary, f"{grid.model}: {c['ok']} of {c['total']} runs ok ({c['computed']} computed, "
                         f"{c['resumed']} resumed, {c['failed']} failed) in {summary['wall_s']:.1f} s on "
                         f"{summary['workers']} workers{rate}; results: {out}")


def cmd_spread(args) -> None:
    """Profiles over a verification sample of the production spread; Ctrl-C keeps the finished runs."""
    from dctctrl import spread, sweep

    evaluations = sweep.split_list(args.model_variant, "--model-variant")
    try:
        study = api.spread(args.model, args.profiles, front=args.front, spread_file=args.spread, n=args.n,
                           seed=args.seed, evaluations=evaluations, baseline=args.baseline, workers=args.workers,
                           scheduler=args.scheduler, compiled=args.compiled, out=args.out)
    except sweep.SweepStopped as exc:
        print(exc, file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    summary = study.summary()
    text = "\n".join(f"{ev}:\n" + report.markdown_table(spread.TABLE_HEADER, spread.table_rows(summary["statistics"], ev))
                     for ev in study.plan.evaluations)
    c = summary["counts"]
    _emit(args, summary, f"{text}{c['ok']} of {c['total']} runs ok ({c['computed']} computed, {c['resumed']} "
                         f"resumed) in {summary['wall_s']:.1f} s; results: {study.out}")


def cmd_optimize(args) -> None:
    if args.design != "no-backlash" or args.spread is not None:
        return _robust_optimize(args)
    p = _load(args.model)
    out = _out_dir(args, "optimize", p, "no-backlash")
    front = api.optimize(p, args.max_time, front=args.front, knots=args.knots, max_second_bump=args.max_second_bump,
                         max_sleeve_force=args.max_sleeve_force, max_iter=args.max_iter, workers=args.workers,
                         verbose=args.verbose, progress=args.progress)
    with report.results_folder(out) as tmp:
        summary = front.write(tmp, out)
    rows = [[f"{r['max_time_s'] * 1e3:.2f}", f"{r['engagement_time_s'] * 1e3:.2f}", f"{r['clonk_max_rad_s']:.4f}",
             f"{r['predicted']['clonk_max_rad_s']:.4f}", "yes" if r["verified"] else "NO",
             f"{t:.0f}"] for r, t in zip(summary["front"], summary["solve_time_s"])]
    _emit(args, summary, report.markdown_table(["bound [ms]", "time [ms]", "clonk [rad/s]", "predicted clonk",
                                                "verified", "solve [s]"], rows) + f"results: {out}")


def _robust_optimize(args) -> None:
    """``optimize --design backlash-damped`` (or ``--spread``): robust commands, verified on an unseen sample."""
    from dctctrl import sweep

    if args.max_time is not None or args.front is not None:
        raise InputError("--max-time and --front are the nominal optimiser's; a robust design takes its bounds "
                         "from constants' engagement times over the scenarios: --at 5MPa")
    p = _load(args.model)
    at = [profiles.parse_pressure(x, "--at") for x in sweep.split_list(args.at, "--at")]
    evaluations = sweep.split_list(args.verify_model_variant, "--verify-model-variant")
    front = api.robust_optimize(p, at=at, design=args.design, schedule=args.schedule, spread_file=args.spread,
                                scenarios=args.scenarios, first=args.first, seed=args.seed,
                                generations=args.generations, popsize=args.popsize, risk_alpha=args.risk_alpha,
                                risk_weight=args.risk_weight, time_quantile=args.time_quantile,
                                verify_n=args.verify, verify_evaluations=evaluations, workers=args.workers,
                                scheduler=args.scheduler, compiled=args.compiled,
                                out=_out(args, RESULTS_DIR / "optimize" / f"{p.name}-robust-{args.design}"),
                                progress=args.progress)
    data = front.summary()
    rows = [[r["name"], ev, f"{f['clonk_mean_rad_s']:.4f}", f"{f['clonk_p90_rad_s']:.4f}",
             f"{f['time_p90_s'] * 1e3:.2f}", f"{f['mean_ratio']:.2f}", f"{f['p90_ratio']:.2f}",
             "yes" if f["dominates"] else "no", f"{r['design']['wall_s']:.0f}"]
            for r in data["front"] for ev, f in r["verification"].items()]
    _emit(args, {**data, "results_dir": str(front.out)},
          report.markdown_table(["design", "evaluation", "clonk mean", "p90", "time p90 [ms]", "mean / constant",
                                 "p90 / constant", "dominates", "solve [s]"], rows) + f"results: {front.out}")


def cmd_compare(args) -> None:
    p = _load(args.model)
    out = _out(args, RESULTS_DIR / "compare" / p.name)
    cmp = api.compare(p, quick=args.quick, neighbours=args.neighbours, workers=args.workers, compiled=args.compiled,
                      integrator=args.integrator, spread=args.spread, seed=args.seed, spread_file=args.spread_file)
    with report.results_folder(out) as tmp:
        summary = cmp.write(tmp, out)
    c = summary["counts"]
    _emit(args, summary, report.markdown_table(compare.TABLE_HEADER, compare.table_rows(summary["profiles"]))
          + f"{c['ok']} of {c['rows']} rows ok in {cmp.wall_s:.1f} s on {cmp.workers} workers; results: {out}")


def _time_option(text: str) -> float:
    """A time [s] from ``40ms``, ``0.04s`` or ``0.04``."""
    t = text.strip().lower()
    scale = 1e-3 if t.endswith("ms") else 1.0
    t = t[:-2] if t.endswith("ms") else t[:-1] if t.endswith("s") else t
    try:
        v = float(t) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a time (e.g. 40ms or 0.04)") from None
    if not np.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive finite time")
    return v


def _prior_weight(text: str):
    return "auto" if text.strip() == "auto" else _positive_float(text)


def _fraction(text: str) -> float:
    v = _positive_float(text)
    if v >= 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a fraction below 1 (0.001 = 0.1%)")
    return v


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not np.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive finite number")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive integer")
    return v


def _compiled_option(sp) -> None:
    sp.add_argument("--compiled", action="store_true",
                    help="run the stage functions as C, compiled once per machine (same results, about 2x faster "
                    "after a first compile of 15-20 s)")


def _spread_count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v != 0 and v < 2:
        raise argparse.ArgumentTypeError(f"{text!r}: a spread needs at least 2 members (0: none)")
    return v


def _integrator_option(sp) -> None:
    sp.add_argument("--integrator", choices=simulate.ENGAGED_METHODS, default=simulate.Options.engaged,
                    help="how the engaged stage after lock-up is integrated: 'exact' propagates the driveline "
                    "exactly between contact events (piecewise affine; 'exact-python' with its grid loop in "
                    "Python instead of C), 'cvodes' integrates the whole stage with CVODES (default "
                    f"{simulate.Options.engaged})")


def _neighbour_count(text: str) -> int:
    v = _positive_int(text)
    if v < 2:
        raise argparse.ArgumentTypeError(f"{text!r}: a spread needs at least 2 runs")
    return v


def make_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="dctctrl", description="Synchronizer control design for DCT powertrains.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(sp, variant=True):
        sp.add_argument("model", nargs="?", help="parameter file or name in models/ (default: reference)")
        if variant:
            sp.add_argument("--backlash", action="store_true", help="use the backlash model (every lash in contact)")
        sp.add_argument("--out", help="results folder")
        sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")

    sp = sub.add_parser("modes", help="damped free-vibration table (paper's Table 1) and mode shapes")
    common(sp)
    sp.set_defaults(func=cmd_modes)

    sp = sub.add_parser("bode", help="Bode plots from engine torque, synchronizer torque or line pressure to "
                        "propshaft speeds")
    common(sp)
    sp.add_argument("--input", default=BODE_DEFAULT_INPUTS,
                    help=f"inputs, comma-separated, of {', '.join(BODE_INPUTS)} (default {BODE_DEFAULT_INPUTS}); "
                    "p_L is the line-pressure command, linearised in the blocking stage")
    sp.add_argument("--pressure", help="with --input p_L: constant line pressure of the engagement whose "
                    "mid-blocking state is the operating point, e.g. 2MPa (default 2MPa)")
    sp.add_argument("--csv", action="store_true", help="also save the frequency response as CSV")
    sp.add_argument("--fmin", type=_positive_float, default=1.0, help="lowest frequency [Hz] (default 1)")
    sp.add_argument("--fmax", type=_positive_float, default=1e4, help="highest frequency [Hz] (default 10000)")
    sp.add_argument("--points", type=_positive_int, default=801, help="number of frequencies (default 801)")
    sp.set_defaults(func=cmd_bode)

    sp = sub.add_parser("calibrate", help="fit parameters to target modal data")
    common(sp)
    sp.add_argument("--targets", help="CSV with frequency_hz[,damping_ratio] (default: the paper's Table 1 column of the variant)")
    sp.add_argument("--fit", help="comma-separated parameters to fit (default: stiffnesses, open inertias and dampings; "
                    "with --backlash the mesh, bearing and dog-tooth parameters)")
    sp.add_argument("--prior-weight", type=_prior_weight, default="auto",
                    help="pull toward the start values per log-unit, or 'auto' (default): the largest weight of "
                    "1, 0.316, ..., 1e-4 with every target frequency within --accuracy")
    sp.add_argument("--accuracy", type=_fraction, default=None,
                    help="with --prior-weight auto: largest relative frequency deviation accepted (default 0.001; "
                    "0.05 with --backlash)")
    sp.add_argument("--required", type=_positive_int, default=None,
                    help="with --prior-weight auto: how many targets must lie within --accuracy (default all)")
    sp.add_argument("--keep", help="targets CSV of the other variant fitted at the same time and kept within "
                    "--keep-tol (default: with --backlash the no-backlash Table 1 column; 'none' for none)")
    sp.add_argument("--keep-tol", type=_fraction, default=2e-4,
                    help="frequency scale of the kept targets' residuals (default 0.0002)")
    sp.add_argument("--loss", choices=cal.LOSSES, default=None,
                    help="least-squares loss (default linear; soft_l1 with --backlash, so that the backlash "
                    "modes the model cannot reach weigh less)")
    sp.add_argument("--max-nfev", type=_positive_int, default=500, help="evaluation budget (default 500)")
    sp.add_argument("--save-model", help="also write the calibrated TOML to this path")
    sp.set_defaults(func=cmd_calibrate)

    sp = sub.add_parser("simulate", help="simulate a synchronizer engagement")
    common(sp)
    sp.add_argument("--pressure", help="constant line pressure, e.g. 2MPa, 20bar, 2e6Pa (default 2MPa)")
    sp.add_argument("--profile", help="pressure profile TOML (a file or a name in controllers/)")
    sp.add_argument("--chamfer", choices=["+", "-"], default="+", help="dog chamfer alignment (default +)")
    sp.add_argument("--rtol", type=_positive_float, default=simulate.Options.rtol, help="relative tolerance")
    sp.add_argument("--atol", type=_positive_float, default=simulate.Options.atol, help="absolute tolerance")
    _compiled_option(sp)
    _integrator_option(sp)
    sp.add_argument("--format", action="append", choices=["csv", "mat"], default=[],
                    help="also write trajectories as CSV or MAT (repeatable)")
    sp.add_argument("--neighbours", type=_neighbour_count, default=0, metavar="N",
                    help="also run N-1 neighbours, the line pressure scaled by 1 + k*1e-5, and report the clonk's "
                    "spread and the runs' separation (the backlash rattle after lock-up is chaotic)")
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("spread", help="profiles judged over a sample of the production spread (friction, oil "
                        "temperature, alignment, regulator, timing, lash)")
    sp.add_argument("profiles", nargs="*", metavar="PROFILE",
                    help="constant pressures (5MPa), names in controllers/ or profile files")
    sp.add_argument("--model", help="parameter file or name in models/ (default: reference)")
    sp.add_argument("--front", action="store_true", help="add every profile of the model's saved optimal front")
    sp.add_argument("--spread", help="distribution file or name in models/ (default: spread)")
    sp.add_argument("--model-variant", default=",".join(("no-backlash", "backlash-damped")),
                    help="evaluations, comma-separated, of no-backlash, backlash (calibrated contacts) and "
                    "backlash-damped (default no-backlash,backlash-damped)")
    sp.add_argument("--n", type=_neighbour_count, default=64, help="members of the sample (default 64)")
    sp.add_argument("--seed", type=int, default=1, help="seed of the sample (default 1)")
    sp.add_argument("--baseline", default="equal-time",
                    help="what each profile is set against member by member: equal-time (default: the constant "
                    "of equal nominal engagement time), none, or a pressure such as 5MPa")
    sp.add_argument("--workers", type=_positive_int, help="local worker processes (default 2)")
    sp.add_argument("--scheduler", help="run on a Dask distributed cluster: scheduler address tcp://host:port")
    _compiled_option(sp)
    sp.add_argument("--out", help="results folder (default results/spread/<model>; resumed when it holds a run)")
    sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sp.set_defaults(func=cmd_spread)

    sp = sub.add_parser("optimize", help="optimal line-pressure profiles: the verified front of engagement time "
                        "against post-lockup clonk (nominal, no backlash; or robust over the spread with "
                        "--design backlash-damped)")
    common(sp, variant=False)
    sp.add_argument("--design", default="no-backlash", choices=("no-backlash", "backlash-damped"),
                    help="the model the design runs on: no-backlash (default; without --spread the nominal "
                    "optimiser, with --spread a robust design) or backlash-damped (robust design over the "
                    "spread's scenarios on the backlash model with damped contacts)")
    sp.add_argument("--spread", help="robust design over this distribution (file or name in models/; default "
                    "spread with --design backlash-damped)")
    sp.add_argument("--schedule", default="event", choices=("event", "time", "both"),
                    help="robust design: the command family, phases started on sensed events (default) or at "
                    "fixed times, or both")
    sp.add_argument("--at", default="1MPa,2MPa,3MPa,4MPa,5MPa,10MPa",
                    help="robust design: one design at each of these constants' engagement-time quantile over "
                    "the scenarios, comma-separated (default 1MPa,2MPa,3MPa,4MPa,5MPa,10MPa)")
    sp.add_argument("--scenarios", type=_positive_int, default=12, help="robust design: scenarios (default 12)")
    sp.add_argument("--first", type=int, default=64,
                    help="robust design: first scenario's member number (default 64, after the verification sample)")
    sp.add_argument("--seed", type=int, default=1, help="robust design: seed of scenarios and sample (default 1)")
    sp.add_argument("--generations", type=_positive_int, default=12,
                    help="robust design: CMA-ES generations per design (default 12)")
    sp.add_argument("--popsize", type=_positive_int, default=None,
                    help="robust design: commands per generation (default CMA-ES's, 10 for 8 parameters)")
    sp.add_argument("--risk-alpha", type=float, default=0.75,
                    help="robust design: level of the clonk's tail, CVaR at this level (default 0.75)")
    sp.add_argument("--risk-weight", type=float, default=0.5,
                    help="robust design: weight of the tail against the mean (default 0.5)")
    sp.add_argument("--time-quantile", type=float, default=0.9,
                    help="robust design: quantile of the engagement time held within the bound (default 0.9)")
    sp.add_argument("--verify", type=_neighbour_count, default=64,
                    help="robust design: members of the verification sample (default 64)")
    sp.add_argument("--verify-model-variant", default="backlash-damped,no-backlash",
                    help="robust design: evaluations of the verification (default backlash-damped,no-backlash)")
    sp.add_argument("--scheduler", help="robust design: run on a Dask distributed cluster (scheduler address)")
    _compiled_option(sp)
    sp.add_argument("--max-time", type=_time_option, default=None, metavar="T",
                    help="one optimum: minimum clonk with engagement time <= T (e.g. 40ms)")
    sp.add_argument("--front", type=_positive_int, default=None, metavar="N",
                    help="N bounds spaced between constant 10 MPa's and 1 MPa's engagement times (default: the "
                    "engagement times of constant 1, 2, 3, 4, 5 and 10 MPa)")
    sp.add_argument("--knots", type=_positive_int, default=20, help="knots of the piecewise-linear command (default 20)")
    sp.add_argument("--max-second-bump", type=_positive_float, default=None, metavar="R",
                    help="also bound the second-bump ratio (peak sleeve force in dog indexing over the peak in "
                    "blocking) by R, e.g. 0.333 (the industry's target)")
    sp.add_argument("--max-sleeve-force", type=_positive_float, default=None, metavar="N",
                    help="also bound the peak sleeve axial force up to lock-up [N]")
    sp.add_argument("--max-iter", type=_positive_int, default=40,
                    help="trust-region iterations per start (default 40)")
    sp.add_argument("--workers", type=_positive_int, default=2,
                    help="processes that solve a bound's warm starts at once (default 2; 1: in this process)")
    sp.add_argument("--verbose", action="store_true", help="one line per trust-region iteration on stderr")
    sp.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                    help="progress on stderr, a bar on a terminal and a line per finished bound elsewhere "
                    "(default; --no-progress: none)")
    sp.set_defaults(func=cmd_optimize)

    sp = sub.add_parser("compare", help="constant, open-loop, shaped and optimal pressure profiles on one model, "
                        "with and without backlash")
    common(sp, variant=False)
    sp.add_argument("--quick", action="store_true",
                    help="small set: 2 and 5 MPa, two_level and the first saved optimum; no damped contacts, "
                    "4 neighbours")
    sp.add_argument("--neighbours", type=_neighbour_count, default=None, metavar="N",
                    help="runs per backlash ensemble (default 16, with --quick 4)")
    sp.add_argument("--workers", type=_positive_int, default=2, help="local worker processes (default 2)")
    sp.add_argument("--spread", type=_spread_count, default=0, metavar="N",
                    help="also run every row on N members of the production spread (models/spread.toml) and add "
                    "their mean, median and 90th percentile (default 0: none)")
    sp.add_argument("--spread-file", help="distribution file for --spread (default: spread)")
    sp.add_argument("--seed", type=int, default=1, help="seed of the --spread sample (default 1)")
    _compiled_option(sp)
    _integrator_option(sp)
    sp.set_defaults(func=cmd_compare)

    sp = sub.add_parser("bench", help="benchmark the simulator against the paper's solver and scipy")
    sp.add_argument("model", nargs="?", help="parameter file or name in models/ (default: reference)")
    sp.add_argument("--quick", action="store_true", help="smoke run: one case, short window")
    sp.add_argument("--out", help="results folder")
    sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sp.set_defaults(func=cmd_bench)

    sp = sub.add_parser("run", help="run an experiment shipped with dctctrl (experiments/)")
    sp.add_argument("experiment", help=f"experiment name: {', '.join(experiment_names())}")
    sp.add_argument("--quick", action="store_true", help="small, fast version (smoke test)")
    sp.add_argument("--out", help="results folder")
    sp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("sweep", help="a grid of engagements in parallel (local processes or a Dask cluster)")
    common(sp)
    sp.add_argument("--pressure",
                    help="constant line pressures: LO:HI:N (N points, ends included) or a list, e.g. 1MPa,2.5MPa "
                    "(default 1MPa:10MPa:10 without --profile)")
    sp.add_argument("--profile",
                    help="pressure profiles: names in controllers/ or TOML files, comma-separated, e.g. "
                    "two_level,ramp (with --pressure: both)")
    sp.add_argument("--chamfer", default="+,-", help="chamfer alignments, e.g. + or +,- (default +,-; "
                    "write --chamfer=-,+ when the list starts with -)")
    sp.add_argument("--variant", help="model variants, e.g. no-backlash,backlash (default both)")
    sp.add_argument("--param", action="append", default=[], metavar="SECTION.FIELD=VALUES",
                    help="also sweep a parameter: v1,v2,... or LO:HI:N (repeatable)")
    sp.add_argument("--workers", type=_positive_int, help="local worker processes (default 2)")
    sp.add_argument("--scheduler", help="run on a Dask distributed cluster: scheduler address tcp://host:port")
    sp.add_argument("--rtol", type=_positive_float, default=simulate.Options.rtol, help="relative tolerance")
    sp.add_argument("--atol", type=_positive_float, default=simulate.Options.atol, help="absolute tolerance")
    _compiled_option(sp)
    sp.set_defaults(func=cmd_sweep)
    return ap


def _interrupt(_signum, _frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit code (see the module docstring)."""
    matplotlib.use("Agg")  # figures go to files; the command line, not the library, picks the backend
    main_thread = threading.current_thread() is threading.main_thread()
    # a batch scheduler's or kill's stop takes Ctrl-C's path: finished runs are kept, the workers stopped
    old_term = signal.signal(signal.SIGTERM, _interrupt) if main_thread else None
    try:
        return _run(argv)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old_term)


def _run(argv: list[str] | None) -> int:
    try:
        args = make_parser().parse_args(argv)
        if getattr(args, "command", None) == "bode" and args.fmin >= args.fmax:
            raise InputError(f"dctctrl bode: --fmin {args.fmin:g} must be below --fmax {args.fmax:g}")
        args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, inside the handlers below, not at interpreter exit
    except BrokenPipeError:
        # the reader of stdout is gone (``| head``): no traceback, and none at exit when Python flushes stdout
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 141
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except SolverError as exc:
        print(f"solver error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("interrupted; no partial results were kept", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
