"""Engagement studies: run pressure series, tabulate and plot (used by ``experiments/``).

Every number here comes from the :class:`dctctrl.simulate.Result` methods and
:mod:`dctctrl.metrics` (the clonk metric, the spectra and the band energy are
defined there once); this module only runs cases, tabulates and plots.
"""

from __future__ import annotations

import sys
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from dctctrl import measures as engagement
from dctctrl import contacts, metrics, profiles, report
from dctctrl.powertrain import STAGES
from dctctrl.profiles import Profile
from dctctrl.simulate import Options, Result, Simulator, kept, structure_key

#: Quick-mode solver settings (about 3-4 s a run).
QUICK_OPTIONS = Options(rtol=1e-6, atol=1e-8)
#: Full-mode solver settings: the simulator defaults (the tightest level of the convergence study).
FULL_OPTIONS = Options()
#: The band of the paper's Fig. 5 discussion ("more frequencies ... between 1000 and 3000 Hz").
BAND_1_3_KHZ = (1000.0, 3000.0)
CLONK_BAND_HZ = metrics.CLONK_BAND_HZ
#: Stages with a duration, in order (cone_lock is an instant).
TIMED_STAGES = tuple(s for s in STAGES if s != "engaged")  # total time per stage (a stage may recur)


def log(msg: str) -> None:
    """Progress on stderr (stdout belongs to ``dctctrl ... --json``)."""
    print(msg, file=sys.stderr, flush=True)


@dataclass
class Case:
    """One simulated engagement and its label."""

    label: str
    pressure_pa: float
    variant: str
    chamfer: int
    result: Result
    wall_s: float


def run_cases(p, pressure_pa: float, variant: str, options: Options, chamfers=(+1,), label: str = "") -> list[Case]:
    """One :class:`Simulator` for (params, constant pressure, variant, options), one run per chamfer."""
    t0 = time.perf_counter()
    sim = Simulator(p, profiles.constant(pressure_pa), variant, options)
    build = time.perf_counter() - t0
    out = []
    for c in chamfers:
        t1 = time.perf_counter()
        res = sim.run(c)
        wall = time.perf_counter() - t1 + (build if not out else 0.0)
        lab = label or f"{variant} {pressure_pa / 1e6:g} MPa chamfer {'+' if c > 0 else '-'}"
        log(f"  {lab}: engagement {1e3 * res.engagement_time_s:.2f} ms, clonk max "
            f"{res.clonk().max_rad_s:.4g} rad/s ({wall:.1f} s)")
        out.append(Case(lab, pressure_pa, variant, c, res, wall))
    return out


def run_one(p, pressure_pa: float, variant: str, options: Options, chamfer: int = +1, label: str = "") -> Case:
    return run_cases(p, pressure_pa, variant, options, (chamfer,), label)[0]


#: Relative line-pressure step between the members of an ensemble. Far below the resolution of
#: a line-pressure regulator, and far above round-off: members part within a few ms of
#: lock-up when the response is chaotic, so their spread samples the whole clonk window.
ENSEMBLE_STEP = 1e-5
#: Relative line-pressure step of the pair that measures how fast runs separate (Lyapunov exponent).
PREDICTABILITY_STEP = 1e-9
#: Contact damping of the "damped contacts" control case, read from the damped-contact model
#: ``models/reference_damped_contacts.toml``: a damping ratio ``contacts.ZETA`` on each contact's own
#: mass-spring (:mod:`dctctrl.contacts`), against the near-zero values the calibration to the
#: paper's Table 1 gives (N m s/rad for the splines, N s/m for the meshes).
DAMPED_CONTACTS = contacts.damped_contacts()


#: Simulators :func:`run_scaled` keeps in this process, the most recently used last.
_SIMULATORS: OrderedDict = OrderedDict()
#: How many it keeps (a build is about a second interpreted; each holds its stage functions).
SIMULATOR_CACHE = 8


def simulator(p, profile: Profile, variant: str, options: Options) -> Simulator:
    """A simulator that runs ``p`` and ``profile``: a kept one of the same parameter structure, variant,
    options and profile shape (it runs any such set and profile as a new one would), else a new one."""
    return kept(_SIMULATORS, (structure_key(p), variant, options, profile.n_segments), SIMULATOR_CACHE,
                lambda: Simulator(p, profile, variant, options), lambda sim: sim.accepts(profile))


def run_scaled(p, profile: Profile, variant: str, options: Options, chamfer: int, factors, labels) -> list[Case]:
    """Engagements with every pressure of ``profile`` multiplied by each of ``factors``, on one simulator
    (:func:`simulator`)."""
    t0 = time.perf_counter()
    sim = simulator(p, profile, variant, options)
    out = []
    for factor, label in zip(factors, labels):
        prof = profile.scaled(factor)
        res = sim.run(chamfer, profile=prof, params=p)
        out.append(Case(label, prof.max_pressure(), variant, chamfer, res, time.perf_counter() - t0))
        t0 = time.perf_counter()
    return out


def neighbour_factor(profile: Profile, k: int, n: int, p_max: float, step: float = ENSEMBLE_STEP) -> float:
    """The line-pressure scale of ensemble member ``k`` of ``n``: ``1 + k step``, or ``1 - k step`` when the
    upward members of ``profile`` would pass ``p_max`` [Pa] (an optimum that touches the limit)."""
    return 1 + k * step if profile.max_pressure() * (1 + (n - 1) * step) <= p_max else 1 - k * step


def ensemble(p, profile: Profile, variant: str, options: Options, n: int, step: float = ENSEMBLE_STEP,
             label: str = "", chamfer: int = +1, workers: int = 1, first: int = 0,
             log_members: bool = True) -> list[Case]:
    """``n`` engagements with the line pressure scaled by ``1 + k * step``, ``k = first .. first+n-1``
    (:func:`neighbour_factor`: downwards for a profile at the pressure limit).

    Member 0 is the nominal run; ``first > 0`` gives members disjoint from those of
    a ``first = 0`` ensemble (a search screens on them, so that the reported
    ensemble is not the one it selected on). One simulator serves every member (the profile's
    values are parameters of its functions); ``workers > 1`` splits the members
    into that many contiguous blocks, one simulator per process. A member's
    ``wall_s`` includes the build for the first member of each block where
    :func:`simulator` builds one.
    """
    members = range(first, first + n)
    factors = [neighbour_factor(profile, k, first + n, p.actuator.p_max, step) for k in members]
    labels = [f"{label} member {k}" for k in members]
    workers = max(1, min(workers, n))
    blocks = [slice(i * n // workers, (i + 1) * n // workers) for i in range(workers)]
    jobs = [(p, profile, variant, options, chamfer, factors[b], labels[b]) for b in blocks]
    if workers == 1:
        cases = run_scaled(*jobs[0])
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # forkserver: the parent holds CasADi state that a plain fork would copy mid-use
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("forkserver")) as ex:
            cases = [c for block in ex.map(run_scaled, *zip(*jobs)) for c in block]
    for c in cases if log_members else ():
        log(f"  {c.label}: engagement {1e3 * c.result.engagement_time_s:.2f} ms, clonk max "
            f"{c.result.clonk().max_rad_s:.4g} rad/s ({c.wall_s:.1f} s)")
    return cases


def neighbours(results: list[Result], step: float = ENSEMBLE_STEP) -> dict:
    """Clonk spread over the members of an :func:`ensemble` and the separation of the first two."""
    clonks = [r.clonk().max_rad_s for r in results]
    div = predictability(results[0], results[1])
    return {"n": len(results), "pressure_step_rel": step, "clonk_max_rad_s": spread(clonks),
            "clonk_max_members_rad_s": clonks,
            "engagement_spread_rel": float(np.ptp([r.engagement_time_s for r in results])
                                           / results[0].engagement_time_s),
            "lyapunov_1_s": div.lyapunov_1_s, "horizon_ms": None if np.isinf(div.horizon_s) else 1e3 * div.horizon_s}


def spread(values) -> dict:
    """Mean, sample standard deviation and standard error of the mean of ``values``."""
    v = np.asarray(values, dtype=float)
    sd = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return {"n": int(v.size), "mean": float(v.mean()), "std": sd, "sem": float(sd / np.sqrt(v.size))}


#: Combined standard errors beyond which one ensemble mean is significantly below another.
SIGNIFICANT_SE = 2.0


def margin_se(mean: float, sem: float, other_mean: float, other_sem: float) -> float:
    """How many combined standard errors ``mean`` lies below ``other_mean``:
    ``(other_mean - mean) / sqrt(sem**2 + other_sem**2)`` (NaN when both SEMs are zero)."""
    se = float(np.hypot(sem, other_sem))
    return (other_mean - mean) / se if se > 0 else float("nan")


def predictability(a: Result, b: Result, level_fraction: float = 0.05) -> metrics.Divergence:
    """Separation of two runs' propshaft element speeds (rigid body removed) after ``a``'s lock-up.

    The horizon is where the separation reaches ``level_fraction`` of ``a``'s clonk max.
    """
    level = level_fraction * max(a.clonk().max_rad_s, 1e-12)
    return metrics.divergence(a.t, element_speeds(a), b.t, element_speeds(b), a.lockup["t_s"],
                              metrics.CLONK_WINDOW_S, level)


# ------------------------------------------------------------------ measures

def element_speeds(res: Result) -> np.ndarray:
    """Propshaft element speeds with the rigid-body motion removed (as in the clonk metric), shape (n, 4)."""
    speeds = np.column_stack([res.signals[f"omega_{b}"] for b in res.propshaft])
    ratios = np.array([res.rigid_ratios[b] for b in res.propshaft])
    return metrics.remove_rigid_body(speeds, res.signals["omega_T"], ratios)


def spectra(res: Result) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude spectra of the propshaft element speeds over the clonk window after lock-up (Figs. 4/5)."""
    return metrics.amplitude_spectrum(res.t, element_speeds(res), res.lockup["t_s"], metrics.CLONK_WINDOW_S)


def band_energy(res: Result, band=BAND_1_3_KHZ) -> np.ndarray:
    """Band energy of each element's spectrum [(rad/s)^2] (:func:`dctctrl.metrics.band_energy`)."""
    f, a = spectra(res)
    return np.atleast_1d(metrics.band_energy(f, a, band))


def peak_frequencies(res: Result, band=CLONK_BAND_HZ) -> list[float]:
    """Frequency of the largest spectral line of each element inside ``band`` [Hz]."""
    f, a = spectra(res)
    sel = (f >= band[0]) & (f <= band[1])
    return [float(f[sel][np.argmax(a[sel, k])]) for k in range(a.shape[1])]


def stage_durations_ms(res: Result) -> dict:
    """Total time in each of :data:`TIMED_STAGES` [ms] (0 for a stage never visited)."""
    d = engagement.stage_durations_s(res)
    return {n: 1e3 * d.get(n, 0.0) for n in TIMED_STAGES}


def measures(res: Result) -> dict:
    """The numbers every engagement table reports (JSON-able floats), from :func:`dctctrl.measures.engagement_measures`."""
    m = res.measures()
    return {
        "engagement_time_ms": 1e3 * m.engagement_time_s,
        "clonk_elements_rad_s": [float(v) for v in m.clonk.elements_rad_s],
        "clonk_max_rad_s": m.clonk_max_rad_s,
        "lockup_impulse_nms": m.lockup_impulse_nms,
        "slip_at_lockup_rad_s": m.slip_at_lockup_rad_s,
        "second_bump_ratio": m.second_bump_ratio,
        "jerk_peak_m_s3": m.jerk_peak_m_s3,
        "band_energy_1_3khz": [float(v) for v in band_energy(res)],
        "peak_hz": peak_frequencies(res),
        "stage_ms": {n: 1e3 * m.stage_durations_s.get(n, 0.0) for n in TIMED_STAGES},
        "energy_residual_rel": m.energy_residual_rel,
    }


def options_dict(o: Options) -> dict:
    return {"rtol": o.rtol, "atol": o.atol, "dt_out_s": o.dt_out, "event_tol_s": o.event_tol}


#: CSV columns of :func:`measure_row`, after the caller's leading columns.
MEASURE_HEADER = (["engagement_time_ms"] + [f"clonk_SH{k} [rad/s]" for k in range(1, 5)] + ["clonk_max [rad/s]"]
                  + ["lockup_impulse [N m s]", "slip_at_lockup [rad/s]", "second_bump_ratio"]
                  + [f"E_1_3kHz_SH{k} [(rad/s)^2]" for k in range(1, 5)]
                  + [f"peak_SH{k} [Hz]" for k in range(1, 5)]
                  + [f"{n} [ms]" for n in TIMED_STAGES] + ["energy_residual_rel"])


def measure_row(m: dict) -> list[str]:
    return ([f"{m['engagement_time_ms']:.4f}"] + [f"{v:.5g}" for v in m["clonk_elements_rad_s"]]
            + [f"{m['clonk_max_rad_s']:.5g}", f"{m['lockup_impulse_nms']:.5g}", f"{m['slip_at_lockup_rad_s']:.4f}",
               fmt(m["second_bump_ratio"], ".4f")]
            + [f"{v:.5g}" for v in m["band_energy_1_3khz"]] + [f"{v:.0f}" for v in m["peak_hz"]]
            + [f"{m['stage_ms'][n]:.4f}" for n in TIMED_STAGES] + [f"{m['energy_residual_rel']:.3g}"])


# ------------------------------------------------------------------ figures

def _shade(ax, stages):
    for s in stages:
        if s["end_s"] > s["start_s"] and s["name"] != "engaged":
            ax.axvspan(1e3 * s["start_s"], 1e3 * s["end_s"], color=report.STAGE_COLORS.get(s["name"], "0.9"),
                       alpha=0.8, lw=0, label=s["name"])


def plot_speeds(cases: list[Case], path: Path, title: str, after_ms: float = 40.0, ncols: int = 2) -> None:
    """Sleeve/hub and gear speeds against time, one panel per case (the paper's Figs. 2 and 3)."""
    n = len(cases)
    ncols = min(ncols, n)
    nrows = -(-n // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(6.5 * ncols, 3.6 * nrows), squeeze=False)
    for ax, c in zip(axes.flat, cases):
        r = c.result
        t = 1e3 * r.t
        _shade(ax, r.stages)
        ax.plot(t, r.signals["omega_S2"], lw=1.0, label="sleeve / hub S2")
        ax.plot(t, r.signals["omega_P2"], lw=1.0, label="gear P2")
        ax.plot(t, r.signals["omega_R2"], "--", lw=0.7, color="0.4", label="blocker ring R2")
        t_lock = 1e3 * r.lockup["t_s"]
        ax.axvline(t_lock, color="k", lw=0.8, ls=":")
        ax.set_xlim(0, t_lock + after_ms)
        sel = r.t <= r.lockup["t_s"] + 1e-3 * after_ms
        lo = min(r.signals["omega_S2"][sel].min(), r.signals["omega_P2"][sel].min())
        hi = max(r.signals["omega_S2"][sel].max(), r.signals["omega_P2"][sel].max())
        pad = 0.08 * (hi - lo)
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_title(f"{c.label}: engagement {1e3 * r.engagement_time_s:.1f} ms", fontsize=10)
        ax.set_xlabel("time since pressure command [ms]")
        ax.set_ylabel("speed [rad/s]")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    fig.legend(list(uniq.values()), list(uniq.keys()), loc="lower center", ncol=min(len(uniq), 6), fontsize=8)
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.06 if nrows > 1 else 0.1, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_spectra(series: list[tuple[str, Result, dict]], path: Path, title: str, extra_band=None) -> None:
    """Amplitude spectra of the 4 propshaft element speeds, one panel per element, one line per series.

    ``series``: ``(label, result, matplotlib line kwargs)``. The clonk band is shaded orange,
    ``extra_band`` (e.g. 1-3 kHz) hatched.
    """
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    for label, res, kw in series:
        f, a = spectra(res)
        for k, ax in enumerate(axes):
            ax.semilogy(f, a[:, k] + 1e-12, lw=0.8, label=label, **kw)
    for k, ax in enumerate(axes):
        ax.axvspan(*CLONK_BAND_HZ, color="orange", alpha=0.12, label="clonk band 300-5000 Hz")
        if extra_band:
            ax.axvspan(*extra_band, facecolor="none", edgecolor="0.5", hatch="//", lw=0, alpha=0.5,
                       label=f"{extra_band[0]:g}-{extra_band[1]:g} Hz")
        ax.set_xlim(0, 6000)
        ax.set_ylim(bottom=1e-6)
        ax.set_ylabel(f"element {k + 1} (SH{k + 1})\namplitude [rad/s]")
        ax.grid(which="both", alpha=0.3)
    axes[-1].set_xlabel("frequency [Hz]")
    handles, labels = axes[0].get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    axes[0].legend(list(uniq.values()), list(uniq.keys()), fontsize=7, ncol=4, loc="upper right")
    axes[0].set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def pressure_colors(pressures_mpa) -> dict:
    cmap = plt.get_cmap("viridis")
    n = max(len(pressures_mpa) - 1, 1)
    return {p: cmap(0.9 * i / n) for i, p in enumerate(sorted(pressures_mpa))}


def fmt(v, spec=".4g") -> str:
    """``format(v, spec)``, or ``-`` for a missing value (e.g. no second-bump ratio without a blocking stage)."""
    return "-" if v is None else format(v, spec)
