"""Simulation benchmark: our simulator against the paper's solver settings and tuned scipy.

All timings come from one run of this module, side by side on the same machine,
and are reported as ratios (the machines are shared and noisy). Accuracy is
measured against a tight-tolerance reference run of our simulator: relative
error of the engagement time, of the clonk metric and of the final state.

Our rows carry the integrator's counters (steps, right-hand-side and Jacobian
evaluations, linear solves) and its wall time per step; a ``limit`` row per
case multiplies the measured step count by the cheapest measured cost per step
(:func:`limit`): the real-time factor that step count allows with nothing but
the integrator running, and the cost per step the target would need.
"""

from __future__ import annotations

import time
from dataclasses import replace as dc_replace

import numpy as np

from dctctrl import integrators, profiles
from dctctrl import params as params_mod
from dctctrl.integrators import Cvodes, Scipy
from dctctrl.simulate import Options, Simulator

#: The paper's MATLAB ode45 settings (section 4): max step 1e-6 s (1e-7 s with backlash).
PAPER = {"no-backlash": Scipy("RK45", max_step=1e-6, rtol=1e-4, atol=1e-7),
         "backlash": Scipy("RK45", max_step=1e-7, rtol=1e-4, atol=1e-7)}
#: Candidates for the best-tuned scipy method (implicit, with the exact Jacobian).
TUNED = [("LSODA", 1e-7), ("BDF", 1e-7), ("Radau", 1e-7), ("BDF", 1e-8)]
FINAL_SIGNALS = ("omega_SH1", "omega_SH2", "omega_SH3", "omega_SH4", "omega_T", "x_sleeve")


def _timed(params, pressure, variant, options):
    sim = Simulator(params, profiles.constant(pressure), variant, options)
    t0 = time.perf_counter()
    res = sim.run(+1)
    return res, time.perf_counter() - t0


def _accuracy(res, ref) -> dict:
    final = np.array([res.signals[s][-1] for s in FINAL_SIGNALS])
    final_ref = np.array([ref.signals[s][-1] for s in FINAL_SIGNALS])
    scale = np.maximum(np.abs(final_ref), 1e-3)
    return {"engagement_time_rel": abs(res.engagement_time_s / ref.engagement_time_s - 1),
            "clonk_rel": abs(res.clonk().max_rad_s / ref.clonk().max_rad_s - 1),
            "final_state_rel": float(np.max(np.abs(final - final_ref) / scale))}


def _no_worse(a: dict, b: dict) -> bool:
    """``a`` is at least as accurate as ``b`` in engagement time and clonk (10% slack on the latter)."""
    return a["engagement_time_rel"] <= max(b["engagement_time_rel"], 1e-6) and a["clonk_rel"] <= max(
        1.1 * b["clonk_rel"], 1e-3)


def _as_accurate(a: dict, b: dict) -> bool:
    """``a`` is at least as accurate as ``b`` in every measure (no slack)."""
    return all(a[k] <= b[k] for k in ("engagement_time_rel", "clonk_rel", "final_state_rel"))


#: Our tolerances, loosest first, searched for the one as accurate as the paper's method (atol = rtol / 100).
LADDER = (1e-8, 1e-9, 3e-10, 1e-10, 1e-11)
#: Tolerances of the reference run that accuracies are measured against, per variant: the
#: paper's max-step-bound RK45 is accurate to about 1e-6 (no backlash), so its reference
#: must be tighter still.
REFERENCE_RTOL = {"no-backlash": 1e-12, "backlash": 1e-10}


def equal_accuracy(params, pressure, variant, opts, target: dict, ref) -> tuple[dict | None, list]:
    """The loosest of :data:`LADDER` at which our simulator is :func:`_as_accurate` as ``target``.

    Returns that level as ``{"rtol", "wall_s", "accuracy"}`` (``None`` if no level
    is), and every level tried, in the same form.
    """
    tried = []
    for rtol in LADDER:
        res, wall = _timed(params, pressure, variant, dc_replace(opts, rtol=rtol, atol=rtol * 1e-2))
        tried.append({"rtol": rtol, "wall_s": wall, "accuracy": _accuracy(res, ref)})
        if _as_accurate(tried[-1]["accuracy"], target):
            return tried[-1], tried
    return None, tried


#: Simulated window over which the paper's method is timed [s]. Its step is capped
#: at max_step, so its cost grows linearly with simulated time; the full-run cost
#: is that measured rate times the engagement's simulated duration.
PAPER_WINDOW = 0.005


def _window(params, pressure, variant, opts) -> tuple[np.ndarray, float]:
    """The first stage's state after :data:`PAPER_WINDOW` from the initial state, and the wall time [s]."""
    sim = Simulator(params, profiles.constant(pressure), variant, opts)
    st = sim.stages["free_fly_1"]
    x0 = sim.initial_state()
    p = np.concatenate([sim.stage_parameters("free_fly_1"), [0.0]])
    t0 = time.perf_counter()
    x, _ = st.integ.advance(x0, p, PAPER_WINDOW)
    return x, time.perf_counter() - t0


def _state_error(x, ref) -> float:
    """Largest error over the states, relative above 1e-3 of their unit and absolute below [-]."""
    return float(np.max(np.abs(x - ref) / (np.abs(ref) + 1e-3)))


def paper_cost(params, pressure, variant, opts, method: Scipy, sim_time: float) -> tuple[float, float, dict]:
    """Extrapolated wall time of ``method`` over ``sim_time``, its wall per simulated second, and accuracy.

    The accuracy compares the end state of the timed window (the first stage's
    right-hand side, integrated through its events) from ``method`` and from our
    default CVODES against CVODES at rtol 1e-12 (:func:`_state_error`).
    """
    x_paper, wall = _window(params, pressure, variant, dc_replace(opts, integrator=method))
    x_ours, _ = _window(params, pressure, variant, opts)
    x_ref, _ = _window(params, pressure, variant, dc_replace(opts, rtol=1e-12, atol=1e-14))
    rate = wall / PAPER_WINDOW
    return rate * sim_time, rate, {"paper_window_state_rel": _state_error(x_paper, x_ref),
                                   "dctctrl_window_state_rel": _state_error(x_ours, x_ref)}


def solver_figures(res) -> dict:
    """Step counts and per-step cost of one run (:attr:`dctctrl.simulate.Result.solver_stats`).

    ``us_per_step`` is the integrator's wall time per step [us], everything the
    solver does (right-hand side, Jacobian, quadratures, factorisations, CasADi's
    calls); ``post_lockup_steps`` counts the steps of the engaged stage (the clonk
    window after lock-up).
    """
    total, engaged = res.solver_stats["total"], res.solver_stats["stages"]["engaged"]
    steps = max(total["steps"], 1)
    return {"cvodes_steps": total["steps"], "rhs_evals": total["rhs_evals"], "jac_evals": total["jac_evals"],
            "linear_solves": total["newton_iters"], "integrator_calls": total["calls"],
            "integrator_wall_s": total["wall_s"], "us_per_step": 1e6 * total["wall_s"] / steps,
            "rhs_us_per_step": 1e6 * (total["rhs_wall_s"] + total["quad_wall_s"]) / steps,
            "jac_us_per_step": 1e6 * total["jac_wall_s"] / steps,
            "post_lockup_steps": engaged["steps"], "post_lockup_wall_s": engaged["wall_s"],
            "post_lockup_us_per_step": 1e6 * engaged["wall_s"] / max(engaged["steps"], 1)}


#: Real-time factors the performance issue asks for.
TARGET_RT = {"no-backlash": 10.0, "backlash": 2.0}


def limit(fig: dict, sim_time: float, window: float, target: float) -> dict:
    """What the step count allows at the measured cost per step.

    Parameters
    ----------
    fig : dict
        :func:`solver_figures` of a run.
    sim_time : float
        Simulated time of the run [s].
    window : float
        Simulated time after lock-up [s] (the clonk window, ``Options.post_lockup``).
    target : float
        Real-time factor aimed at.

    Returns
    -------
    dict
        ``integrator_only_s``: steps times cost per step [s]; ``rt_limit``: the
        real-time factor with nothing but those steps; ``rt_limit_window``: the
        same over the clonk window alone (its steps and their cost);
        ``us_per_step_for_target``: the cost per step [us] that ``target`` needs
        at this step count.
    """
    t_all = 1e-6 * fig["cvodes_steps"] * fig["us_per_step"]
    t_win = 1e-6 * fig["post_lockup_steps"] * fig["post_lockup_us_per_step"]
    return {"steps": fig["cvodes_steps"], "post_lockup_steps": fig["post_lockup_steps"],
            "us_per_step": fig["us_per_step"], "integrator_only_s": t_all, "rt_limit": sim_time / t_all,
            "rt_limit_window": window / t_win, "target_rt": target,
            "us_per_step_for_target": 1e6 * sim_time / (target * fig["cvodes_steps"])}


def refine_propshaft(p, elements: int):
    """The same uniform propshaft in ``elements`` lumps: total inertia and total compliance kept."""
    n0 = p.propshaft.elements
    return params_mod.replace(p, {
        "propshaft.elements": elements,
        "propshaft.J_element": p.propshaft.J_element * n0 / elements,
        "propshaft.k_element": p.propshaft.k_element * (elements + 1) / (n0 + 1),
        "propshaft.c_element": p.propshaft.c_element * (elements + 1) / (n0 + 1),
    })


def run(params, quick: bool = False, progress=print, compiled: bool | None = None,
        full_paper: bool | None = None) -> dict:
    """Measure everything; returns the rows and the JSON summary of ``dctctrl bench``.

    ``compiled`` (default: not ``quick``) adds our simulator on compiled stage
    functions (``Options(compiled=True)``), timed after its build; the build,
    with any compiling the cache did not spare, is reported as ``build_s``.
    ``summary["engaged_stage"]`` is :func:`engaged_stage` and ``summary["cvodes_setup"]``
    :func:`cvodes_setup` (their rows are added to ``rows``).
    ``full_paper`` (default: not ``quick``) also runs the paper's method over the
    whole no-backlash engagement (minutes) and compares it with ours at the
    loosest tolerance of :data:`LADDER` that is as accurate in every measure
    (:func:`equal_accuracy`): that is then the ``speedup_vs_paper_method``;
    otherwise the speedup is the window-extrapolated cost against our default
    tolerances (``paper_method_basis`` says which).
    """
    compiled = (not quick) if compiled is None else compiled
    # a full run of the paper's method takes minutes (no backlash; half an hour with backlash, not run)
    full_paper = (not quick) if full_paper is None else full_paper
    compiled = compiled and integrators.compiler() is not None
    # every method here integrates the whole run, the engaged stage included, through its integrator:
    # ours is CVODES (the exact engaged stage has its own benchmark, engaged_stage)
    ours_opts = Options(engaged="cvodes")
    variants = ["no-backlash"] if quick else ["no-backlash", "backlash"]
    pressures = [10e6] if quick else [2e6, 10e6]
    paper_methods = PAPER
    tuned = TUNED[1:2] if quick else TUNED
    rows, summary = [], {"speedup_vs_paper_method": {}, "speedup_vs_best_scipy": {}, "realtime_factor": {},
                         "accuracy": {}, "solver": {}, "limit": {}}
    if compiled:
        summary.update({"speedup_vs_paper_method_compiled": {}, "speedup_vs_best_scipy_compiled": {},
                        "realtime_factor_compiled": {}})
    for variant in variants:
        for pressure in pressures:
            key = f"{variant}@{pressure / 1e6:g}MPa"
            r_ref = REFERENCE_RTOL[variant]
            ref, _ = _timed(params, pressure, variant, dc_replace(ours_opts, rtol=r_ref, atol=r_ref * 1e-2))
            ours, w_ours = _timed(params, pressure, variant, ours_opts)
            acc_ours = _accuracy(ours, ref)
            sim_time = float(ours.t[-1])
            fig = solver_figures(ours)
            rows.append({"case": key, "method": "dctctrl CVODES", "wall_s": w_ours, **acc_ours, **fig})
            summary["solver"][key] = {"dctctrl": fig}
            progress(f"{key}: dctctrl {w_ours:.2f} s, {fig['cvodes_steps']} steps, {fig['us_per_step']:.1f} us/step")
            fastest = (fig, w_ours)
            if compiled:
                t0 = time.perf_counter()
                sim = Simulator(params, profiles.constant(pressure), variant, dc_replace(ours_opts, compiled=True))
                build = time.perf_counter() - t0
                t0 = time.perf_counter()
                res = sim.run(+1)
                w_c = time.perf_counter() - t0
                fig_c = solver_figures(res)
                rows.append({"case": key, "method": "dctctrl CVODES compiled", "wall_s": w_c, **_accuracy(res, ref),
                             **fig_c, "build_s": build})
                summary["solver"][key]["dctctrl_compiled"] = fig_c
                progress(f"{key}: dctctrl compiled {w_c:.2f} s (build {build:.1f} s), {fig_c['us_per_step']:.1f} us/step")
                fastest = min(fastest, (fig_c, w_c), key=lambda fw: fw[1])
            lim = limit(fastest[0], sim_time, ours_opts.post_lockup, TARGET_RT[variant])
            summary["limit"][key] = lim
            rows.append({"case": key, "method": (
                f"limit: {lim['steps']} steps ({lim['post_lockup_steps']} after lock-up) x {lim['us_per_step']:.1f} "
                f"us/step -> RT <= {lim['rt_limit']:.2f} (clonk window {lim['rt_limit_window']:.2f}); "
                f"RT {lim['target_rt']:g} needs {lim['us_per_step_for_target']:.2f} us/step"),
                "wall_s": lim["integrator_only_s"]})
            progress(f"{key}: {rows[-1]['method']}")
            w_paper, rate, win = paper_cost(params, pressure, variant, ours_opts, paper_methods[variant], sim_time)
            rows.append({"case": key, "method": f"paper: RK45 max_step {paper_methods[variant].max_step:g} "
                         f"(extrapolated from a {1e3 * PAPER_WINDOW:g} ms window)", "wall_s": w_paper,
                         "wall_per_simulated_s": rate, "final_state_rel": win["paper_window_state_rel"]})
            summary["accuracy_paper_window"] = {**summary.get("accuracy_paper_window", {}), key: win}
            progress(f"{key}: paper RK45 {w_paper:.1f} s (extrapolated); {1e3 * PAPER_WINDOW:g} ms window state "
                     f"error {win['paper_window_state_rel']:.1e} against ours {win['dctctrl_window_state_rel']:.1e}")
            basis = "extrapolated from the window; ours at the default tolerances"
            w_ours_paper, w_c_paper = w_ours, (w_c if compiled else None)
            if full_paper and variant == "no-backlash":
                # the target's comparison: a measured full run, and ours at equal or better accuracy
                paper_res, w_paper = _timed(params, pressure, variant, dc_replace(ours_opts, integrator=PAPER[variant]))
                acc_paper = _accuracy(paper_res, ref)
                rows.append({"case": key, "method": f"paper: RK45 max_step {paper_methods[variant].max_step:g} "
                             "(full run)", "wall_s": w_paper, **acc_paper})
                eq, tried = equal_accuracy(params, pressure, variant, ours_opts, acc_paper, ref)
                eq_c = None
                if compiled and eq:
                    # compiled results are bit-identical: time the level the search found, do not search again
                    rtol = eq["rtol"]
                    res_c, w = _timed(params, pressure, variant,
                                      dc_replace(ours_opts, rtol=rtol, atol=rtol * 1e-2, compiled=True))
                    eq_c = {"rtol": rtol, "wall_s": w, "accuracy": _accuracy(res_c, ref)}
                summary["paper_equal_accuracy"] = {**summary.get("paper_equal_accuracy", {}),
                                                   key: {"paper": acc_paper, "dctctrl": eq, "dctctrl_compiled": eq_c,
                                                         "tried": tried}}
                for e in tried:
                    rows.append({"case": key, "method": f"dctctrl CVODES rtol {e['rtol']:g}"
                                 + (" (as accurate as the paper's run)" if e is eq else ""),
                                 "wall_s": e["wall_s"], **e["accuracy"]})
                if eq_c:
                    rows.append({"case": key, "method": f"dctctrl CVODES compiled rtol {eq_c['rtol']:g} (as accurate "
                                 "as the paper's run)", "wall_s": eq_c["wall_s"], **eq_c["accuracy"]})
                w_ours_paper = eq["wall_s"] if eq else None
                w_c_paper = eq_c["wall_s"] if eq_c else None
                basis = (f"measured full run; ours at rtol {eq['rtol']:g}, the loosest as accurate in every measure"
                         if eq else "measured full run; no tolerance of ours as accurate")
                progress(f"{key}: paper RK45 full run {w_paper:.1f} s; as accurate: ours at rtol "
                         f"{eq['rtol'] if eq else '-'} {w_ours_paper or float('nan'):.2f} s")
            summary["paper_method_basis"] = {**summary.get("paper_method_basis", {}), key: basis}
            best = None
            for method, rtol in tuned:
                opts = dc_replace(ours_opts, integrator=Scipy(method, rtol=rtol, atol=rtol * 1e-2))
                try:
                    res, w = _timed(params, pressure, variant, opts)
                except Exception as exc:  # a method that fails is reported, not fatal
                    rows.append({"case": key, "method": f"scipy {method} rtol {rtol:g}", "wall_s": float("nan"),
                                 "error": str(exc).splitlines()[0]})
                    continue
                acc = _accuracy(res, ref)
                rows.append({"case": key, "method": f"scipy {method} rtol {rtol:g}", "wall_s": w, **acc})
                progress(f"{key}: scipy {method} {rtol:g} {w:.2f} s")
                if _no_worse(acc, acc_ours) and (best is None or w < best[1]):
                    best = (f"{method} rtol {rtol:g}", w)
            summary["speedup_vs_paper_method"][key] = w_paper / w_ours_paper if w_ours_paper else None
            summary["speedup_vs_best_scipy"][key] = (best[1] / w_ours) if best else None
            summary["realtime_factor"][key] = sim_time / w_ours
            if compiled:
                summary["speedup_vs_paper_method_compiled"][key] = w_paper / w_c_paper if w_c_paper else None
                summary["speedup_vs_best_scipy_compiled"][key] = (best[1] / w_c) if best else None
                summary["realtime_factor_compiled"][key] = sim_time / w_c
            summary["accuracy"][key] = {"dctctrl": acc_ours,
                                        "best_scipy": best[0] if best else "none reached our accuracy"}
    # one build serves every pressure (a sweep worker, an ensemble): the build against the run
    t0 = time.perf_counter()
    sim = Simulator(params, profiles.constant(2e6), "no-backlash", ours_opts)
    build = time.perf_counter() - t0
    reused = []
    for mpa in (4, 6, 8):
        t0 = time.perf_counter()
        sim.run(+1, profile=profiles.constant(mpa * 1e6))
        reused.append(time.perf_counter() - t0)
    rows.append({"case": "no-backlash@4,6,8MPa", "method": "dctctrl CVODES, one build for every pressure",
                 "wall_s": float(np.mean(reused)), "build_s": build})
    summary["reuse"] = {"build_s": build, "run_s": reused}
    progress(f"one build ({build:.2f} s) for 3 pressures: {float(np.mean(reused)):.2f} s per run")
    # cost growth with propshaft refinement
    sizes = [4, 8] if quick else [4, 8, 16, 32]
    walls, nxs = [], []
    for n in sizes:
        p = refine_propshaft(params, n)
        res, w = _timed(p, 10e6, "no-backlash", ours_opts)
        walls.append(w)
        nxs.append(Simulator(p, profiles.constant(10e6), "no-backlash", ours_opts).stages["engaged"].model.nx)
        rows.append({"case": f"propshaft {n} elements", "method": "dctctrl CVODES", "wall_s": w, "nx": nxs[-1]})
        progress(f"propshaft {n}: {w:.2f} s, nx {nxs[-1]}")
    summary["dof_exponent"] = float(np.polyfit(np.log(nxs), np.log(walls), 1)[0])
    summary["dof_scaling"] = [{"elements": n, "nx": x, "wall_s": w} for n, x, w in zip(sizes, nxs, walls)]
    # the engaged stage by both methods, per stage and variant (ensembles in full mode only)
    engaged = engaged_stage(quick=quick, progress=progress)
    rows += engaged["rows"]
    summary["engaged_stage"] = engaged
    # the CVODES configuration before and now (compiled, as the README's main command runs)
    setup = cvodes_setup(quick=quick, progress=progress, compiled=compiled)
    rows += setup["rows"]
    summary["cvodes_setup"] = setup
    return {"rows": rows, "summary": summary}


# ------------------------------------------------------------------ the engaged stage: exact against CVODES

#: Cases of the engaged-stage comparison: ``(label, model in models/, variant)``.
ENGAGED_CASES = (("no-backlash", "reference", "no-backlash"), ("backlash", "reference", "backlash"),
                 ("backlash-damped", "reference_damped_contacts", "backlash"))
#: Tolerance at which the no-backlash engaged stage is compared with CVODES (both runs; same lock-up).
EQUALITY_RTOL = 1e-10


def stage_times(res) -> dict:
    """Wall and CPU time [s] of a run before lock-up and in the engaged stage (the stage loops' own clocks)."""
    st = res.solver_stats["stages"]
    pre = [v for n, v in st.items() if n != "engaged"]
    return {"pre_lockup_wall_s": sum(v["loop_wall_s"] for v in pre), "pre_lockup_cpu_s": sum(v["loop_cpu_s"] for v in pre),
            "engaged_wall_s": st["engaged"]["loop_wall_s"], "engaged_cpu_s": st["engaged"]["loop_cpu_s"]}


def _timed_methods(p, pressure, variant, methods: dict, repeats: int) -> dict:
    """Per method (``{label: Options}``): the run with the least wall time of ``repeats``, alternating the methods."""
    sims = {m: Simulator(p, profiles.constant(pressure), variant, o) for m, o in methods.items()}
    best = {}
    for _ in range(repeats):
        for m, sim in sims.items():
            w0, c0 = time.perf_counter(), time.process_time()
            res = sim.run(+1)
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            if m not in best or wall < best[m][1]:
                best[m] = (res, wall, cpu)
    return best


def _ensemble_clonks(p, pressure, variant, options: Options, n: int) -> list[float]:
    """Clonk max [rad/s] of the ``n`` neighbours of constant ``pressure`` [Pa] (as ``dctctrl compare``)."""
    from dctctrl import studies

    return [c.result.clonk().max_rad_s for c in studies.ensemble(p, profiles.constant(pressure), variant, options,
                                                                 n, log_members=False)]


def _ensemble_figures(clonks: dict) -> dict:
    """The ensembles of two methods ``{label: clonks}`` (the first is the reference) and their agreement."""
    from dctctrl import studies

    ref, new = clonks.values()
    a, b = (studies.spread(v) for v in (ref, new))
    se = float(np.hypot(a["sem"], b["sem"]))
    member = np.abs(np.array(new) / np.array(ref) - 1)
    return {**dict(zip(clonks, (a, b))), "difference_se": abs(a["mean"] - b["mean"]) / se if se > 0 else float("nan"),
            "spread_rel": a["std"] / a["mean"], "member_clonk_rel_max": float(member.max()),
            "member_clonk_rel_median": float(np.median(member))}


def engaged_stage(quick: bool = False, progress=print, compiled: bool = False, neighbours: int = 16,
                  repeats: int = 3, ensembles: bool = True) -> dict:
    """The engaged stage by the exact piecewise-affine method against CVODES, measured in one run.

    The exact stage runs with its grid loop in C (``"exact"``) and in Python
    (``"exact-python"``), so that the loop's gain is measured in the same run.

    Parameters
    ----------
    quick : bool
        One pressure (10 MPa), no ensembles, one repeat: a smoke run.
    compiled : bool
        Both methods on compiled stage functions.
    neighbours : int
        Members of each equality ensemble (the line pressure scaled by ``1 + k 1e-5``).
    repeats : int
        Runs per method and case; the one with the least wall time is reported.
    ensembles : bool
        Measure the ensemble means (most of the time of a full run).

    Returns
    -------
    dict
        ``rows``: per case, pressure and method the wall and CPU time [s] before lock-up and of
        the engaged stage, the run's wall time, its real-time factor (simulated over wall
        seconds) and the engaged-stage speed-up; ``equality``: the no-backlash engaged stage
        against CVODES at rtol :data:`EQUALITY_RTOL` (clonk and engagement time, relative), the
        single-run clonk agreement at the default tolerances (against CVODES, and as ``<case>@python-loop``
        the C loop against the Python one), and per backlash case and
        pressure the ensemble means with their standard errors (not in ``quick`` mode).
    """
    opts = Options(compiled=compiled)
    pressures = [10e6] if quick else [2e6, 10e6]
    cases = ENGAGED_CASES[::2] if quick else ENGAGED_CASES
    rows, equality = [], {"single_run": {}, "ensembles": {}}
    for label, model, variant in cases:
        p = params_mod.load(params_mod.MODELS_DIR / f"{model}.toml")
        for pressure in pressures:
            key = f"{label}@{pressure / 1e6:g}MPa"
            methods = {m: dc_replace(opts, engaged=m) for m in ("cvodes", "exact", "exact-python")}
            best = _timed_methods(p, pressure, variant, methods, 1 if quick else repeats)
            times = {m: stage_times(r) for m, (r, _, _) in best.items()}
            for m, (res, wall, cpu) in best.items():
                rows.append({"case": key, "method": f"engaged {m}", "wall_s": wall, "cpu_s": cpu, **times[m],
                             "realtime_factor": float(res.t[-1]) / wall,
                             "engaged_speedup": times["cvodes"]["engaged_wall_s"] / times[m]["engaged_wall_s"],
                             "events": res.solver_stats["stages"]["engaged"].get("events", ""),
                             "modes": res.solver_stats["stages"]["engaged"].get("modes", "")})
                progress(f"{key} {m}: pre-lockup {times[m]['pre_lockup_wall_s']:.3f} s, engaged "
                         f"{times[m]['engaged_wall_s']:.3f} s wall ({times[m]['engaged_cpu_s']:.3f} s CPU), "
                         f"RT {rows[-1]['realtime_factor']:.2f}")
            equality["single_run"][key] = _relative(best["exact"][0], best["cvodes"][0])
            equality["single_run"][key + "@python-loop"] = _relative(best["exact"][0], best["exact-python"][0])
            if label == "no-backlash":
                tight = dc_replace(opts, rtol=EQUALITY_RTOL, atol=EQUALITY_RTOL * 1e-2)
                r = {m: Simulator(p, profiles.constant(pressure), variant, dc_replace(tight, engaged=m)).run(+1)
                     for m in ("cvodes", "exact")}
                fig = equality["single_run"][key + f"@rtol{EQUALITY_RTOL:g}"] = _relative(r["exact"], r["cvodes"])
                progress(f"{key}: exact against CVODES at rtol {EQUALITY_RTOL:g}: clonk {fig['clonk_rel']:.2e} relative")
            elif ensembles and not quick:
                fig = equality["ensembles"][key] = _ensemble_figures(
                    {m: _ensemble_clonks(p, pressure, variant, methods[m], neighbours) for m in ("cvodes", "exact")})
                progress(f"{key}: ensemble of {neighbours}: CVODES {fig['cvodes']['mean']:.4g} +- "
                         f"{fig['cvodes']['sem']:.2g}, exact {fig['exact']['mean']:.4g} +- {fig['exact']['sem']:.2g} "
                         f"rad/s ({fig['difference_se']:.2f} combined SE; spread {100 * fig['spread_rel']:.2g}%)")
    return {"rows": rows, "equality": equality}


# ------------------------------------------------------------------ CVODES: configurations and loops

#: CVODES configurations of :func:`cvodes_setup`, the one before first: label -> integration method.
CVODES_SETUPS = {"quadratures in CVODES, sparse QR": Cvodes(quadratures_as_states=False),
                 "quadratures as states, sparse QR": Cvodes(options=(("linear_solver", "qr"),)),
                 "quadratures as states, sparse LU": Cvodes()}
#: The label of :class:`~dctctrl.integrators.Cvodes`' default configuration in :data:`CVODES_SETUPS` (the default
#: integrator but for compiled stage functions where the SUNDIALS loop is, :func:`dctctrl.integrators.stage_loop`).
DEFAULT_SETUP = "quadratures as states, sparse LU"
#: The label of the loop in C on the system's SUNDIALS (:mod:`dctctrl.sundials`, locating the events itself), run
#: where it is available.
SUNDIALS_SETUP = "system SUNDIALS looping in C, KLU"


def cvodes_setup(quick: bool = False, progress=print, compiled: bool = True, neighbours: int = 16,
                 repeats: int = 3) -> dict:
    """The CVODES configurations of :data:`CVODES_SETUPS` side by side, measured in one run.

    CasADi times every function call of its integrators with a process-CPU clock (a
    system call), so the calls per step set much of the cost: the energy quadratures
    as states cost no call of their own (:class:`dctctrl.integrators.Cvodes`). Where
    :func:`dctctrl.sundials.available`, :data:`SUNDIALS_SETUP` (no CasADi call at all
    per step) runs beside them.

    Parameters
    ----------
    quick : bool
        One pressure (10 MPa), the no-backlash and damped-contact cases, one repeat, no ensembles.
    compiled : bool
        On compiled stage functions (as ``--compiled``), if there is a C compiler.
    neighbours : int
        Members of each backlash ensemble (the line pressure scaled by ``1 + k 1e-5``).
    repeats : int
        Runs per configuration and case, alternating; the one with the least wall time is reported.

    Returns
    -------
    dict
        ``rows``: per case, pressure and configuration the run's wall and CPU time [s], the
        stage clocks before lock-up and of the engaged stage [s], the real-time factor,
        CVODES steps, CasADi function calls per step (0 for the C loop), the wall time per
        step [us] and the speed-up in wall time over the first configuration; ``equality``:
        per compared pair ``"new against reference"`` (:data:`DEFAULT_SETUP` against the
        first configuration, and :data:`SUNDIALS_SETUP` against :data:`DEFAULT_SETUP`) and
        case, the single-run engagement time and clonk (relative), without backlash also
        both at rtol :data:`EQUALITY_RTOL`, and with backlash the ensemble means (not in
        ``quick`` mode); ``sundials``: ``None`` if the C loop ran, else why not.
    """
    from dctctrl import sundials

    opts = Options(compiled=compiled and integrators.compiler() is not None, engaged="cvodes")
    pressures = [10e6] if quick else [2e6, 10e6]
    cases = ENGAGED_CASES[::2] if quick else ENGAGED_CASES
    setups = dict(CVODES_SETUPS)
    missing = sundials.available()
    if missing is None:
        setups[SUNDIALS_SETUP] = sundials.SundialsCvodes()
    else:
        progress(f"{SUNDIALS_SETUP}: not run ({missing})")
    first = next(iter(setups))
    pairs = [(first, DEFAULT_SETUP)] + ([(DEFAULT_SETUP, SUNDIALS_SETUP)] if missing is None else [])
    rows, equality = [], {f"{b} against {a}": {"single_run": {}, "ensembles": {}} for a, b in pairs}
    for label, model, variant in cases:
        p = params_mod.load(params_mod.MODELS_DIR / f"{model}.toml")
        for pressure in pressures:
            key = f"{label}@{pressure / 1e6:g}MPa"
            methods = {m: dc_replace(opts, integrator=c) for m, c in setups.items()}
            best = _timed_methods(p, pressure, variant, methods, 1 if quick else repeats)
            for m, (res, wall, cpu) in best.items():
                tot = res.solver_stats["total"]
                steps = max(tot["steps"], 1)
                calls = 0 if m == SUNDIALS_SETUP else tot["rhs_evals"] + tot["jac_evals"] + tot["quad_evals"]
                rows.append({"case": key, "method": f"CVODES, {m}", "wall_s": wall, "cpu_s": cpu, **stage_times(res),
                             "realtime_factor": float(res.t[-1]) / wall, "cvodes_steps": tot["steps"],
                             "calls_per_step": calls / steps, "us_per_step": 1e6 * wall / steps,
                             "speedup": best[first][1] / wall})
                progress(f"{key} {m}: {wall:.3f} s ({cpu:.3f} s CPU), {tot['steps']} steps, "
                         f"{rows[-1]['calls_per_step']:.2f} calls per step, x{rows[-1]['speedup']:.2f}")
            # each compared configuration once (the default is in two pairs): without backlash at rtol
            # EQUALITY_RTOL, with backlash its ensemble
            compared = dict.fromkeys(c for pair in pairs for c in pair)
            tight = {m: Simulator(p, profiles.constant(pressure), variant,
                                  dc_replace(methods[m], rtol=EQUALITY_RTOL, atol=EQUALITY_RTOL * 1e-2)).run(+1)
                     for m in compared} if variant == "no-backlash" else {}
            clonks = {m: _ensemble_clonks(p, pressure, variant, methods[m], neighbours)
                      for m in compared} if variant != "no-backlash" and not quick else {}
            for a, b in pairs:
                eq = equality[f"{b} against {a}"]
                eq["single_run"][key] = _relative(best[b][0], best[a][0])
                if variant == "no-backlash":
                    fig = eq["single_run"][key + f"@rtol{EQUALITY_RTOL:g}"] = _relative(tight[b], tight[a])
                    progress(f"{key}, {b} against {a}, both at rtol {EQUALITY_RTOL:g}: clonk {fig['clonk_rel']:.2e}, "
                             f"engagement time {fig['engagement_time_rel']:.2e} relative")
                elif not quick:
                    fig = eq["ensembles"][key] = _ensemble_figures({m: clonks[m] for m in (a, b)})
                    progress(f"{key}: ensemble of {neighbours}: {fig[a]['mean']:.4g} +- {fig[a]['sem']:.2g} ({a}), "
                             f"{fig[b]['mean']:.4g} +- {fig[b]['sem']:.2g} rad/s ({b}): {fig['difference_se']:.2f} "
                             "combined SE")
    return {"rows": rows, "equality": equality, "sundials": missing}


def _relative(new, ref) -> dict:
    """Clonk max and engagement time of run ``new`` relative to run ``ref`` (``new / ref - 1``)."""
    return {"clonk_rel": new.clonk().max_rad_s / ref.clonk().max_rad_s - 1,
            "engagement_time_rel": new.engagement_time_s / ref.engagement_time_s - 1}
