"""The outputs of ``dctctrl optimize``: the verified front, its profiles, figures and report.

:func:`dctctrl.ocp.front` computes the points; this module writes them:

* ``front.csv`` -- one row per bound: simulated and predicted engagement time and
  clonk, verification, second-bump ratio, lock-up impulse, solve time;
* ``front.json`` -- the JSON contract of ``dctctrl optimize --json`` (``{"model", "variant",
  "front": [...], "solve_time_s": [...]}``), with the model's digest so that ``dctctrl
  compare`` reuses a front only for the model it was computed on;
* ``profiles/T<bound>ms.toml`` -- every optimum, loadable by ``dctctrl simulate --profile``;
* ``front.png`` (the front beside the constant-pressure points), ``profiles.png``
  (the optimal commands with their stage timing), ``speeds.png`` and
  ``spectra.png`` (sleeve/hub speeds and propshaft spectra of the point nearest
  constant 5 MPa's engagement time), ``report.md``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import matplotlib.pyplot as plt
from matplotlib import ticker
import numpy as np

from dctctrl import linear, metrics, ocp, params, pressure_linear, report
from dctctrl.errors import InputError
from dctctrl.powertrain import propshaft_bodies
from dctctrl.simulate import Result

FRONT_HEADER = ["max_time_ms", "engagement_time_ms", "clonk_max_rad_s", "predicted_engagement_time_ms",
                "predicted_clonk_max_rad_s", "verified", "time_error_pct", "clonk_error_pct", "sequence_changed",
                "second_bump_ratio", "peak_sleeve_force_n", "force_bounds_met", "lockup_impulse_nms", "solve_time_s",
                "iterations", "solver_status", "warm_start", "profile"]


def model_digest(p: params.PowertrainParams) -> str:
    """SHA-256 of the model's parameter values (not its comments or file name; :func:`dctctrl.params.defining`)."""
    return hashlib.sha256(json.dumps(params.defining(p), sort_keys=True).encode()).hexdigest()


def read_front(path: Path, p: params.PowertrainParams) -> dict:
    """A saved ``front.json`` of model ``p``, checked.

    Every point must be an object with a ``profile`` (the path of its TOML, as written)
    and a boolean ``verified``.

    Raises
    ------
    InputError
        The file is not the optimiser's JSON or belongs to another model (one line
        naming the file and the field).
    """
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not a readable JSON file ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("front"), list):
        raise InputError(f"{path}: missing 'front' (a list of optimal points)")
    if data.get("model") != p.name:
        raise InputError(f"{path}: model = {data.get('model')!r}, expected {p.name!r}")
    for i, point in enumerate(data["front"]):
        where = f"{path}: front[{i}]"
        if not isinstance(point, dict):
            raise InputError(f"{where} must be an object")
        if not isinstance(point.get("profile"), str) or not point["profile"].strip():
            raise InputError(f"{where}.profile: missing (the path of the point's profile TOML)")
        if not isinstance(point.get("verified"), bool):
            raise InputError(f"{where}.verified: missing or not true/false")
    return data


def point_profile(path: Path, point: dict) -> Path:
    """The profile TOML of a point of the front file ``path``: a relative path is taken from the file's folder."""
    toml = Path(point["profile"])
    return toml if toml.is_absolute() else path.parent / toml


def current_front(path: Path, p: params.PowertrainParams) -> list[dict] | None:
    """The points of the saved front ``path`` of model ``p``, each ``profile`` resolved (:func:`point_profile`).

    ``None`` when the file is absent or was computed for other parameter values of the
    model (its ``model_sha256`` differs from :func:`model_digest`; a file without one is
    taken as current).

    Raises
    ------
    InputError
        As :func:`read_front`.
    """
    if not path.is_file():
        return None
    data = read_front(path, p)
    if data.get("model_sha256", model_digest(p)) != model_digest(p):
        return None
    return [{**point, "profile": point_profile(path, point)} for point in data["front"]]


def profile_name(point: ocp.FrontPoint) -> str:
    return f"T{point.max_time_s * 1e3:.2f}ms"


def baselines(p: params.PowertrainParams) -> list[dict]:
    """Engagement time and clonk of the constant-pressure baselines (no backlash)."""
    out = []
    for pa in ocp.BASELINE_PRESSURES:
        res = ocp.constant_run(p, pa)
        out.append({"pressure_pa": pa, "engagement_time_s": res.engagement_time_s,
                    "clonk_max_rad_s": float(res.clonk().max_rad_s), "result": res})
    return out


def dominated_by(base: dict, points: list[ocp.FrontPoint]) -> list[str]:
    """Names of the verified points that dominate ``base``: no slower and strictly quieter, or no louder and
    strictly faster (simulated numbers)."""
    out = []
    for pt in points:
        v = pt.verification
        if not v.verified:
            continue
        if ocp.dominates(v.engagement_time_s, v.clonk_max_rad_s, base["engagement_time_s"], base["clonk_max_rad_s"]):
            out.append(profile_name(pt))
    return out


def summary(p: params.PowertrainParams, points: list[ocp.FrontPoint], folder: Path, bases: list[dict]) -> dict:
    """The ``--json`` object; profile paths under ``folder``."""
    front = []
    for pt in points:
        s, v = pt.solution, pt.verification
        front.append({
            "max_time_s": pt.max_time_s, "engagement_time_s": v.engagement_time_s, "clonk_max_rad_s": v.clonk_max_rad_s,
            "predicted": {"engagement_time_s": s.engagement_time_s, "clonk_max_rad_s": s.clonk_max_rad_s},
            "verified": v.verified, "time_error": v.time_error, "clonk_error": v.clonk_error,
            "sequence_changed": v.sequence_changed, "second_bump_ratio": v.second_bump_ratio,
            "peak_sleeve_force_n": v.peak_sleeve_force_n, "force_bounds_met": v.force_bounds_met,
            "lockup_impulse_nms": v.lockup_impulse_nms, "solver_status": s.status, "iterations": s.iterations,
            "warm_start": pt.warm, "profile": str(folder / "profiles" / f"{profile_name(pt)}.toml"),
        })
    objective = points[0].solution.objective if points else None
    return {
        "model": p.name, "variant": "no-backlash", "model_sha256": model_digest(p), "front": front,
        "max_second_bump": getattr(objective, "max_second_bump", None),
        "max_sleeve_force_n": getattr(objective, "max_sleeve_force_n", None),
        "solve_time_s": [pt.solution.solve_time_s for pt in points],
        "baselines": [{k: v for k, v in b.items() if k != "result"} | {"dominated_by": dominated_by(b, points)}
                      for b in bases],
        "p_rate_max_pa_s": p.actuator.p_rate_max, "p_max_pa": p.actuator.p_max,
    }


def write(p: params.PowertrainParams, points: list[ocp.FrontPoint], bases: list[dict], tmp: Path, out: Path) -> dict:
    """Write every output into ``tmp`` (renamed to ``out`` by the caller); return the summary."""
    (tmp / "profiles").mkdir()
    data = summary(p, points, out, bases)
    for pt, row in zip(points, data["front"]):
        v, s = pt.verification, pt.solution
        head = (f"# Optimal line-pressure command of {p.name} (no backlash), written by dctctrl optimize.\n"
                f"# Minimum post-lockup clonk for engagement time <= {pt.max_time_s * 1e3:.3f} ms{_force_text(data)}.\n"
                f"# Simulated: {v.engagement_time_s * 1e3:.3f} ms, clonk {v.clonk_max_rad_s:.4f} rad/s; "
                f"predicted {s.engagement_time_s * 1e3:.3f} ms, {s.clonk_max_rad_s:.4f} rad/s; "
                f"verified: {str(v.verified).lower()}.\n# model sha256 {data['model_sha256']}\n")
        (tmp / "profiles" / f"{profile_name(pt)}.toml").write_text(head + s.profile.to_toml())
    rows = [[f"{r['max_time_s'] * 1e3:.3f}", f"{r['engagement_time_s'] * 1e3:.3f}", f"{r['clonk_max_rad_s']:.5g}",
             f"{r['predicted']['engagement_time_s'] * 1e3:.3f}", f"{r['predicted']['clonk_max_rad_s']:.5g}",
             r["verified"], f"{100 * r['time_error']:.2f}", f"{100 * r['clonk_error']:.2f}", r["sequence_changed"],
             "" if r["second_bump_ratio"] is None else f"{r['second_bump_ratio']:.3f}",
             "" if r["peak_sleeve_force_n"] is None else f"{r['peak_sleeve_force_n']:.1f}", r["force_bounds_met"],
             f"{r['lockup_impulse_nms']:.4g}", f"{pt.solution.solve_time_s:.1f}", r["iterations"], r["solver_status"],
             r["warm_start"], f"profiles/{profile_name(pt)}.toml"] for pt, r in zip(points, data["front"])]
    report.write_csv(tmp / "front.csv", FRONT_HEADER, rows)
    on_disk = json.loads(json.dumps(data))
    for r, pt in zip(on_disk["front"], points):
        r["profile"] = f"profiles/{profile_name(pt)}.toml"  # relative: the folder may move
    report.write_json(tmp / "front.json", on_disk)
    plot_front(data["front"], bases, p.name, tmp / "front.png")
    _plot_profiles(points, tmp / "profiles.png")
    chosen = _nearest(points, bases)
    excitation = None
    if chosen is not None:
        report.plot_engagement(chosen.verification.result, tmp / "speeds.png")
        report.plot_spectra(chosen.verification.result, tmp / "spectra.png")
        five = next(b for b in bases if b["pressure_pa"] == 5e6)
        excitation = pressure_excitation(p, {"optimal": chosen.verification.result, "constant 5 MPa": five["result"]},
                                         tmp / "excitation.png")
        data["excitation"] = excitation
    (tmp / "report.md").write_text(_markdown(p, points, bases, data, chosen))
    return data


def pressure_excitation(p: params.PowertrainParams, runs: dict, path: Path) -> dict:
    """How much of each command reaches the propshaft in the clonk band, through ``bode --input p_L``.

    The response ``H(f)`` from the line-pressure command to each propshaft element speed
    is the blocking stage linearised at 2 MPa (:mod:`dctctrl.pressure_linear`). For each
    run the command's Fourier transform ``P(f)`` over ``[0, lock-up]`` [Pa s] weighted by
    ``max_k |H_k(f)|`` gives a band excitation ``sqrt(integral over 300-5000 Hz of |P H|^2 df)``
    [rad/s s^0.5]; the figure shows ``|P|``, ``|H|`` and their product.
    """
    sys = pressure_linear.linearize_blocking(p, "no-backlash", 2e6)
    f = np.linspace(1.0, 6000.0, 3000)
    outputs = [f"omega_{b}" for b in propshaft_bodies(p)]
    resp = linear.frequency_response(sys, ["p_L"], outputs, f)
    H = np.max(np.abs(np.array([resp[(o, "p_L")] for o in outputs])), axis=0)
    band = (f >= metrics.CLONK_BAND_HZ[0]) & (f <= metrics.CLONK_BAND_HZ[1])
    out = {"response_peak_hz": float(f[band][np.argmax(H[band])]), "response_peak_rad_s_per_pa": float(H[band].max())}
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    axes[0].semilogy(f, H, "k")
    axes[0].set_ylabel("max |SH speed / p_L| [(rad/s)/Pa]")
    for name, res in runs.items():
        sel = res.t <= res.lockup["t_s"]
        t, pl = res.t[sel], res.signals["p_L"][sel]
        dt = float(np.median(np.diff(t)))
        # the command's transform over the engagement, evaluated on f (pressure before t = 0 is zero)
        P = np.abs(np.exp(-2j * np.pi * np.outer(f, t)) @ (pl * dt))
        E = float(np.sqrt(np.trapezoid((P[band] * H[band]) ** 2, f[band])))
        out[name] = {"band_excitation": E}
        axes[1].semilogy(f, P * H, label=f"{name}: band excitation {E:.3g}")
    axes[1].set_ylabel("|P(f)| |H(f)| [rad/s s]")
    axes[1].set_xlabel("frequency [Hz]")
    for ax in axes:
        ax.axvspan(*metrics.CLONK_BAND_HZ, color="orange", alpha=0.12)
        ax.grid(which="both", alpha=0.3)
    axes[1].legend(fontsize=8)
    axes[0].set_title("line-pressure command to propshaft speed (blocking stage, 2 MPa) and the commands' spectra")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return out


def _nearest(points, bases):
    """The verified point whose engagement time is nearest constant 5 MPa's."""
    five = next((b for b in bases if b["pressure_pa"] == 5e6), None)
    ok = [pt for pt in points if pt.verification.verified]
    if five is None or not ok:
        return None
    return min(ok, key=lambda pt: abs(pt.verification.engagement_time_s - five["engagement_time_s"]))


def plot_front(front: list[dict], baselines: list[dict], model: str, path: Path | None = None):
    """The front beside the constant-pressure baselines: engagement time [ms] against clonk [rad/s].

    Parameters
    ----------
    front : list of dict
        The ``front`` rows of :func:`summary` (or of a saved ``front.json``): simulated
        ``engagement_time_s`` and ``clonk_max_rad_s``, the OCP's ``predicted`` pair and
        ``verified``.
    baselines : list of dict
        ``pressure_pa``, ``engagement_time_s``, ``clonk_max_rad_s`` of each constant pressure.
    model : str
        Model name, for the title.
    path : Path, optional
        File to write; None returns the figure (:func:`dctctrl.report.finish`).
    """
    fig, ax = plt.subplots(figsize=(8, 5.5))
    bt = [1e3 * b["engagement_time_s"] for b in baselines]
    ax.plot(bt, [b["clonk_max_rad_s"] for b in baselines], "s--", color="grey", label="constant pressure")
    for b, t in zip(baselines, bt):
        ax.annotate(f"{b['pressure_pa'] / 1e6:g} MPa", (t, b["clonk_max_rad_s"]), fontsize=8,
                    textcoords="offset points", xytext=(4, 4))
    ver = [r for r in front if r["verified"]]
    unv = [r for r in front if not r["verified"]]
    ax.plot([1e3 * r["engagement_time_s"] for r in ver], [r["clonk_max_rad_s"] for r in ver],
            "o-", color="C0", label="optimal, verified (simulated)")
    if unv:
        ax.plot([1e3 * r["engagement_time_s"] for r in unv], [r["clonk_max_rad_s"] for r in unv], "x", color="C3",
                ms=9, label="optimal, NOT verified")
    ax.plot([1e3 * r["predicted"]["engagement_time_s"] for r in front],
            [r["predicted"]["clonk_max_rad_s"] for r in front], ".", color="C1", label="optimal, predicted by the OCP")
    ax.set_xscale("log")
    for axis in (ax.xaxis.set_major_formatter, ax.xaxis.set_minor_formatter):
        axis(ticker.FormatStrFormatter("%g"))  # 20, 30, 50 ms rather than 2 x 10^1
    ax.set_yscale("log")
    ax.set_xlabel("engagement time [ms]")
    ax.set_ylabel("clonk, max over propshaft elements [rad/s]")
    ax.set_title(f"{model}, no backlash: minimum clonk for an engagement-time bound")
    ax.grid(which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return report.finish(fig, path)


def _plot_profiles(points, path: Path) -> None:
    fig, axes = plt.subplots(len(points), 1, figsize=(9, 1.9 * len(points) + 0.6), sharex=False, squeeze=False)
    for ax, pt in zip(axes[:, 0], points):
        res: Result = pt.verification.result
        t = 1e3 * res.t
        sel = res.t <= res.lockup["t_s"] * 1.05
        report._shade_stages(ax, res.stages, label=pt is points[0])
        ax.plot(t[sel], 1e-6 * res.signals["p_L"][sel], "k", label="p_L command")
        ax.plot(t[sel], 1e-6 * res.signals["p_A"][sel], "C0", lw=0.9, label="apply chamber p_A")
        ax.set_ylabel("MPa")
        ax.set_title(f"bound {pt.max_time_s * 1e3:.1f} ms: engages in {res.engagement_time_s * 1e3:.2f} ms, "
                     f"clonk {pt.verification.clonk_max_rad_s:.3f} rad/s", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3, loc="upper right")
    axes[-1, 0].set_xlabel("time since pressure command [ms]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _force_text(data: dict) -> str:
    """The sleeve-force bounds of a front, as a clause (empty without bounds)."""
    parts = ([f"second-bump ratio <= {data['max_second_bump']:.4g}"] if data.get("max_second_bump") else []) + \
        ([f"peak sleeve force <= {data['max_sleeve_force_n']:.4g} N"] if data.get("max_sleeve_force_n") else [])
    return (", " + " and ".join(parts)) if parts else ""


def _markdown(p, points, bases, data, chosen) -> str:
    bounded = bool(_force_text(data))

    def met(r):
        return "-" if not bounded else "yes" if r["force_bounds_met"] else "**no**"

    rows = [[f"{r['max_time_s'] * 1e3:.2f}", f"{r['engagement_time_s'] * 1e3:.2f}", f"{r['clonk_max_rad_s']:.4f}",
             f"{r['predicted']['engagement_time_s'] * 1e3:.2f}", f"{r['predicted']['clonk_max_rad_s']:.4f}",
             "yes" if r["verified"] else "**no**",
             "-" if r["second_bump_ratio"] is None else f"{r['second_bump_ratio']:.3f}",
             "-" if r["peak_sleeve_force_n"] is None else f"{r['peak_sleeve_force_n']:.0f}", met(r),
             f"{pt.solution.solve_time_s:.0f}", r["solver_status"],
             f"[{profile_name(pt)}](profiles/{profile_name(pt)}.toml)"] for pt, r in zip(points, data["front"])]
    brows = [[f"{b['pressure_pa'] / 1e6:g}", f"{b['engagement_time_s'] * 1e3:.2f}", f"{b['clonk_max_rad_s']:.4f}",
              ", ".join(b["dominated_by"]) or "**none**"] for b in data["baselines"]]
    text = (f"# Optimal line-pressure profiles: {p.name}, no backlash\n\n"
            f"Minimum post-lockup propshaft clonk subject to an engagement-time bound (epsilon constraint){_force_text(data)}, "
            f"line pressure within [0, {p.actuator.p_max / 1e6:g}] MPa and slopes within "
            f"{p.actuator.p_rate_max / 1e6:g} MPa/s. Engagement time and clonk are the full simulator's "
            "(the optimum re-run from its TOML); a point is verified when they agree with the OCP's prediction "
            f"within {100 * ocp.TIME_TOL:g}% and {100 * ocp.CLONK_TOL:g}%.\n\n"
            "![front](front.png)\n\n"
            + report.markdown_table(["bound [ms]", "time [ms]", "clonk [rad/s]", "predicted time [ms]",
                                     "predicted clonk [rad/s]", "verified", "second bump", "peak sleeve force [N]",
                                     "force bounds met", "solve [s]", "solver", "profile"], rows)
            + "\n## Constant-pressure baselines\n\n"
            + report.markdown_table(["p [MPa]", "time [ms]", "clonk [rad/s]", "dominated by"], brows)
            + "\n![profiles](profiles.png)\n")
    if chosen is not None:
        five = next(b for b in bases if b["pressure_pa"] == 5e6)
        ratio = chosen.verification.clonk_max_rad_s / five["clonk_max_rad_s"]
        text += (f"\n## Against constant 5 MPa\n\nThe verified optimum nearest 5 MPa's engagement time "
                 f"({five['engagement_time_s'] * 1e3:.2f} ms) engages in "
                 f"{chosen.verification.engagement_time_s * 1e3:.2f} ms with clonk "
                 f"{chosen.verification.clonk_max_rad_s:.4f} rad/s: {ratio:.3f} of 5 MPa's "
                 f"{five['clonk_max_rad_s']:.4f} rad/s.\n\n![speeds](speeds.png)\n\n![spectra](spectra.png)\n")
        ex = data.get("excitation")
        if ex:
            a, b = ex["optimal"]["band_excitation"], ex["constant 5 MPa"]["band_excitation"]
            text += (f"\n## Which pressure frequencies reach the clonk band\n\nThe response from the line-pressure "
                     f"command to the propshaft speeds (`dctctrl bode --input p_L`, blocking stage at 2 MPa) peaks in "
                     f"the band at {ex['response_peak_hz']:.0f} Hz ({ex['response_peak_rad_s_per_pa']:.3g} (rad/s)/Pa). "
                     f"Weighted by it, the optimal command's band content is {a:.3g} against constant 5 MPa's "
                     f"{b:.3g} ({a / b:.2f}x), while its clonk is {ratio:.2f}x. Where the two ratios differ, the "
                     "stage events (cone lock, dog indexing, lock-up), which this linear view does not see, set "
                     "the clonk.\n\n![excitation](excitation.png)\n")
    return text


# calling the module runs the Python API's workflow of the same name (dctctrl.api.optimize)
from dctctrl.workflows import callable_module  # noqa: E402 - the module is complete here

callable_module(__name__)
