"""Every measure of one simulated engagement, defined once.

:func:`engagement_measures` builds them all from a :class:`dctctrl.simulate.Result`;
``Result.summary``, the studies, the sweep and the benchmark call it (or the single
functions here) and assemble none of these numbers themselves. The signal-level
definitions (clonk filter, impulse, force ratio, jerk) are in :mod:`dctctrl.metrics`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from dctctrl import metrics

#: The stage that ends an engagement (lock-up).
FINAL_STAGE = "engaged"
#: Window after the trap over which the backlash lock-up impulse is taken [s].
IMPULSE_WINDOW_S = 5e-3


def engagement_time_s(res) -> float:
    """From the pressure command (t = 0) to full engagement (the start of ``engaged``) [s]."""
    return metrics.engagement_time(res.stages, final_stage=FINAL_STAGE)


def stage_durations_s(res) -> dict:
    """Total time spent in each stage [s] (a stage may recur); stages never visited are absent."""
    d = {}
    for s in res.stages:
        if s["name"] != FINAL_STAGE:
            d[s["name"]] = d.get(s["name"], 0.0) + (float(s["end_s"]) - float(s["start_s"]))
    return d


def lockup_impulse_nms(res) -> float:
    """Angular impulse through the dog teeth at lock-up [N m s].

    No backlash: the plastic impact of gear and hub, :func:`dctctrl.metrics.lockup_impulse`
    of the gear side's reduced inertia and the speed change it takes. With backlash:
    the largest ``|integral of the dog-teeth torque|`` within :data:`IMPULSE_WINDOW_S`
    of the trap, i.e. the momentum the first tooth impacts carry.
    """
    if res.variant == "no-backlash":
        return float(res.lockup["impulse_nms"])
    t0 = res.lockup["t_s"]
    sel = (res.t >= t0) & (res.t <= t0 + IMPULSE_WINDOW_S)
    t, T = res.t[sel], res.signals["T_dog"][sel]
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (T[1:] + T[:-1]) * np.diff(t))])
    return float(np.max(np.abs(integral)))


def second_bump_ratio(res) -> float | None:
    """Peak sleeve axial force in dog indexing over the peak in blocking (:func:`metrics.second_bump_ratio`).

    ``None`` when either stage took no time (e.g. the slip vanished before the cone ran dry).
    """
    names = [s["name"] for s in res.stages if s["end_s"] > s["start_s"]]
    if "blocking" not in names or "dog_indexing" not in names:
        return None
    return metrics.second_bump_ratio(res.t, res.signals["F_axial"], metrics.stage_window(res.stages, "blocking"),
                                     metrics.stage_window(res.stages, "dog_indexing"))


def clonk(res) -> metrics.Clonk:
    """The clonk metric (BRIEF section 4) on the propshaft element speeds after lock-up."""
    speeds = np.column_stack([res.signals[f"omega_{b}"] for b in res.propshaft])
    ratios = np.array([res.rigid_ratios[b] for b in res.propshaft])
    return metrics.clonk(res.t, speeds, res.signals["omega_T"], ratios, res.lockup["t_s"])


def jerk_peak_m_s3(res) -> float:
    """Peak vehicle jerk over the run [m/s^3] (:func:`dctctrl.metrics.jerk` of the wheel's ground speed)."""
    return float(metrics.jerk(res.t, res.signals["omega_T"] * res.wheel_radius_m).peak_m_s3)


@dataclass(frozen=True)
class Measures:
    """The measures of one engagement (SI units; ``None`` where a measure does not exist)."""

    engagement_time_s: float
    stage_durations_s: dict
    lockup_impulse_nms: float
    slip_at_lockup_rad_s: float
    second_bump_ratio: float | None
    clonk: metrics.Clonk
    jerk_peak_m_s3: float | None
    energy_residual_rel: float

    @property
    def clonk_max_rad_s(self) -> float:
        return float(self.clonk.max_rad_s)

    def to_dict(self) -> dict:
        """JSON-able: the clonk as its per-element values and maximum."""
        d = asdict(self)
        d["clonk"] = {"elements_rad_s": [float(v) for v in self.clonk.elements_rad_s],
                      "max_rad_s": self.clonk_max_rad_s}
        return d


def engagement_measures(res) -> Measures:
    """Every measure of the engagement ``res`` (a :class:`dctctrl.simulate.Result`)."""
    sbr = second_bump_ratio(res)
    return Measures(
        engagement_time_s=engagement_time_s(res),
        stage_durations_s=stage_durations_s(res),
        lockup_impulse_nms=lockup_impulse_nms(res),
        slip_at_lockup_rad_s=float(res.lockup["slip_before_rad_s"]),
        second_bump_ratio=None if sbr is None else float(sbr),
        clonk=clonk(res),
        jerk_peak_m_s3=None if res.wheel_radius_m is None else jerk_peak_m_s3(res),
        energy_residual_rel=float(res.audit["residual_rel"]),
    )
