"""Numerical tests of dctctrl.metrics against signals with known answers."""

import numpy as np
import pytest


from dctctrl import metrics
from dctctrl.metrics import (
    amplitude_spectrum,
    band_energy,
    clonk,
    engagement_time,
    jerk,
    lockup_impulse,
    reduced_inertia,
    remove_rigid_body,
    resample_uniform,
    rigid_body_speed,
    second_bump_ratio,
    stage_window,
)

T_LOCK = 0.05
WINDOW = 0.1


def solver_grid(t0=0.0, t1=0.2, dt=5e-6, seed=0, events=(0.05, 0.1234)):
    """Non-uniform, adaptive-solver-like times with repeated event times."""
    rng = np.random.default_rng(seed)
    steps = dt * rng.uniform(0.3, 1.7, size=int(2 * (t1 - t0) / dt))
    t = t0 + np.concatenate([[0.0], np.cumsum(steps)])
    t = t[t < t1]
    t = np.sort(np.concatenate([t, [t1], events, events]))  # each event time written twice
    return t


def rigid_motion(t):
    """A large, slowly varying rigid-body speed (vehicle accelerating, with shuffle)."""
    return 40.0 + 30.0 * t + 2.0 * np.sin(2 * np.pi * 5.5 * t)


RATIOS = np.array([3.7, 3.7, 3.7, 3.7])


# --------------------------------------------------------------------------- resampling

def test_resample_nonuniform_linear_is_exact():
    t = solver_grid()
    y = np.column_stack([3.0 - 2.0 * t, 7.0 * t])
    tu, yu = resample_uniform(t, y, 1e4)
    assert np.allclose(np.diff(tu), 1e-4)
    assert tu[0] == t[0] and tu[-1] <= t[-1] + 1e-12
    assert yu.shape == (tu.size, 2)
    assert np.allclose(yu, np.column_stack([3.0 - 2.0 * tu, 7.0 * tu]), atol=1e-12)


def test_resample_nonuniform_sinusoid():
    t = solver_grid(dt=2e-6)
    y = np.sin(2 * np.pi * 1000 * t)
    tu, yu = resample_uniform(t, y, 50e3, 0.01, 0.19)
    assert yu.ndim == 1
    assert tu[0] == pytest.approx(0.01) and tu[-1] == pytest.approx(0.19)
    # linear interpolation error <= h^2/8 * max|y''| with h <= 1.7 * 2e-6
    assert np.max(np.abs(yu - np.sin(2 * np.pi * 1000 * tu))) < (3.4e-6) ** 2 / 8 * (2 * np.pi * 1000) ** 2


def test_resample_repeated_time_keeps_last():
    t = np.array([0.0, 1.0, 1.0, 2.0])
    y = np.array([0.0, 1.0, 5.0, 5.0])  # jump at the event t = 1
    tu, yu = resample_uniform(t, y, 2.0)
    assert np.allclose(tu, [0, 0.5, 1.0, 1.5, 2.0])
    assert np.allclose(yu, [0, 2.5, 5.0, 5.0, 5.0])  # right-continuous: after the event


def test_resample_errors():
    with pytest.raises(ValueError, match="non-decreasing"):
        resample_uniform([0.0, 2.0, 1.0], [0, 1, 2], 10.0)
    with pytest.raises(ValueError, match="shape"):
        resample_uniform([0.0, 1.0, 2.0], [0, 1], 10.0)
    with pytest.raises(ValueError, match="beyond the data"):
        resample_uniform([0.0, 1.0, 2.0], [0, 1, 2], 10.0, t_end=3.0)
    with pytest.raises(ValueError, match="fs"):
        resample_uniform([0.0, 1.0], [0, 1], 0.0)


# --------------------------------------------------------------------------- rigid body

def test_remove_rigid_body():
    n = 5
    w = np.linspace(1, 2, n)
    r = np.array([2.0, -1.0, 0.5])
    s = w[:, None] * r + np.arange(3)
    assert np.allclose(remove_rigid_body(s, w, r), np.broadcast_to(np.arange(3), (n, 3)))
    assert np.allclose(remove_rigid_body(3.0 * w, w, 3.0), 0.0)
    with pytest.raises(ValueError, match="ratios"):
        remove_rigid_body(s, w, [1.0, 2.0])


def test_rigid_body_speed_projection_ignores_elastic_modes():
    # two-inertia system: rigid shape (1, 1); elastic shape J-orthogonal to it
    J = np.array([2.0, 6.0])
    r = np.array([1.0, 1.0])
    elastic = np.array([3.0, -1.0])  # J1*3 + J2*(-1) = 0
    t = np.linspace(0, 1, 101)
    wr = 10 + t
    s = wr[:, None] * r + np.sin(40 * t)[:, None] * elastic
    assert np.allclose(rigid_body_speed(s, J, r), wr)


# --------------------------------------------------------------------------- clonk

def _clonk_case(f_hz, amp, phase=0.3, window=WINDOW, dt=5e-6):
    t = solver_grid(dt=dt)
    wr = rigid_motion(t)
    osc = amp * np.sin(2 * np.pi * f_hz * t + phase)
    speeds = wr[:, None] * RATIOS + osc[:, None] * np.array([1.0, 0.5, 0.0, -2.0])
    return clonk(t, speeds, wr, RATIOS, T_LOCK, window=window)


def test_clonk_inband_sinusoid_rms():
    A = 0.8
    for phase in (0.0, 0.3, np.pi / 2):
        c = _clonk_case(1000.0, A, phase)
        expect = A / np.sqrt(2) * np.array([1.0, 0.5, 0.0, 2.0])
        assert c.elements_rad_s[0] == pytest.approx(expect[0], rel=0.01)
        assert c.elements_rad_s[1] == pytest.approx(expect[1], rel=0.01)
        assert c.elements_rad_s[2] < 1e-6 * A
        assert c.max_rad_s == pytest.approx(expect[3], rel=0.01)
        assert c.max_rad_s == max(c.elements_rad_s)
    assert c.window_s == WINDOW and c.band_hz == (300.0, 5000.0)
    assert c.fs_hz == pytest.approx(100e3)


def test_clonk_edge_effect_grows_for_short_windows():
    # documented: in-band error ~0.5 % at 100 ms, a few % at 10-20 ms
    A = 1.0
    long_ = abs(_clonk_case(1000.0, A, np.pi / 2, window=0.1).elements_rad_s[0] * np.sqrt(2) - 1)
    short = abs(_clonk_case(1000.0, A, np.pi / 2, window=0.01).elements_rad_s[0] * np.sqrt(2) - 1)
    assert long_ < 0.005
    assert short < 0.06


def test_clonk_out_of_band_sinusoid_rejected():
    A = 0.8
    for phase in (0.0, 1.1, np.pi / 2):
        c = _clonk_case(50.0, A, phase)
        assert c.max_rad_s < 0.01 * A


def test_clonk_band_edge_is_minus_6_db():
    # zero-phase filtering squares the magnitude: half the amplitude at an edge
    c = _clonk_case(5000.0, 1.0, 0.3, dt=2e-6)
    assert c.elements_rad_s[0] * np.sqrt(2) == pytest.approx(0.5, rel=0.02)


def test_clonk_rigid_motion_only_is_zero():
    t = solver_grid()
    wr = rigid_motion(t)
    c = clonk(t, wr[:, None] * RATIOS, wr, RATIOS, T_LOCK)
    assert c.max_rad_s < 1e-9


def test_clonk_errors():
    t = solver_grid()
    wr = rigid_motion(t)
    s = wr[:, None] * RATIOS
    with pytest.raises(ValueError, match="beyond the data"):
        clonk(t, s, wr, RATIOS, t_lockup=0.15)  # 0.15 + 0.1 > 0.2
    with pytest.raises(ValueError, match="Nyquist"):
        clonk(t, s, wr, RATIOS, T_LOCK, fs=8000.0)
    with pytest.raises(ValueError, match="too coarse"):
        tc = np.linspace(0, 0.2, 401)  # 2 kHz sampling
        clonk(tc, np.zeros((401, 1)), np.zeros(401), [1.0], T_LOCK)
    with pytest.raises(ValueError, match="ratios"):
        clonk(t, s, wr, RATIOS[:3], T_LOCK)
    with pytest.raises(ValueError, match="band"):
        clonk(t, s, wr, RATIOS, T_LOCK, band=(5000.0, 300.0))


# --------------------------------------------------------------------------- spectra

def test_amplitude_spectrum_on_bin():
    t = solver_grid(dt=2e-6)
    y = 40.0 + 0.3 * t + 0.25 * np.sin(2 * np.pi * 1570.0 * t + 0.4)  # 1570 Hz = 157 / 0.1 s
    f, a = amplitude_spectrum(t, y, T_LOCK, 0.1, fs=100e3)
    assert f[1] == pytest.approx(10.0)
    k = np.argmax(a)
    assert f[k] == pytest.approx(1570.0, rel=0.02)
    assert a[k] == pytest.approx(0.25, rel=0.02)


def test_amplitude_spectrum_off_bin_two_channels_zero_padded():
    t = solver_grid(dt=2e-6)
    y = np.column_stack([0.25 * np.sin(2 * np.pi * 2013.0 * t), 1.5 * np.sin(2 * np.pi * 3333.3 * t + 1)])
    f, a = amplitude_spectrum(t, y, T_LOCK, 0.1, nfft=2**15)
    assert a.shape == (f.size, 2)
    for ch, (fr, amp) in enumerate([(2013.0, 0.25), (3333.3, 1.5)]):
        k = np.argmax(a[:, ch])
        assert f[k] == pytest.approx(fr, rel=0.02)
        assert a[k, ch] == pytest.approx(amp, rel=0.02)
    # without zero-padding an off-bin peak reads low (Hann scalloping, at most 15 %)
    _, a0 = amplitude_spectrum(t, y[:, 0], T_LOCK, 0.1)
    assert 0.85 * 0.25 < a0.max() < 0.25


def test_amplitude_spectrum_dc_without_detrend():
    t = np.linspace(0, 1, 10001)
    f, a = amplitude_spectrum(t, np.full_like(t, 2.0), 0.0, 0.5, detrend=False)
    assert a[0] == pytest.approx(2.0)
    _, a = amplitude_spectrum(t, 2.0 + 5.0 * t, 0.0, 0.5)
    assert np.max(a) < 1e-9


def test_amplitude_spectrum_errors():
    t = np.linspace(0, 0.1, 1001)
    with pytest.raises(ValueError, match="beyond the data"):
        amplitude_spectrum(t, np.sin(t), 0.05, 0.1)
    with pytest.raises(ValueError, match="nfft"):
        amplitude_spectrum(t, np.sin(t), 0.0, 0.1, nfft=10)


def test_band_energy_compares_variants():
    t = np.arange(20001) / 100e3
    quiet = 0.1 * np.sin(2 * np.pi * 2000 * t) + 1.0 * np.sin(2 * np.pi * 500 * t)
    loud = 0.3 * np.sin(2 * np.pi * 2000 * t) + 1.0 * np.sin(2 * np.pi * 500 * t)
    f, aq = amplitude_spectrum(t, quiet, 0.0, 0.2)
    _, al = amplitude_spectrum(t, loud, 0.0, 0.2)
    eq, el = band_energy(f, aq, (1000, 3000)), band_energy(f, al, (1000, 3000))
    assert el / eq == pytest.approx(9.0, rel=1e-3)
    assert eq == pytest.approx(1.5 * 0.1**2, rel=1e-3)  # Hann main lobe 1, 1/2, 1/2
    e2 = band_energy(f, np.column_stack([aq, al]), (1000, 3000))
    assert np.allclose(e2, [eq, el])


# --------------------------------------------------------------------------- stages, impulse

STAGES = [
    {"name": "free_fly_1", "start_s": 0.0, "end_s": 0.009},
    {"name": "cone", "start_s": 0.009, "end_s": 0.02},
    {"name": "blocking", "start_s": 0.02, "end_s": 0.05},
    {"name": "unblocking", "start_s": 0.05, "end_s": 0.055},
    {"name": "free_fly_2", "start_s": 0.055, "end_s": 0.06},
    {"name": "dog_indexing", "start_s": 0.06, "end_s": 0.0642},
    {"name": "engaged", "start_s": 0.0642, "end_s": 0.2},
]


def test_engagement_time():
    assert engagement_time(STAGES) == pytest.approx(0.0642)
    assert engagement_time(STAGES, final_stage="dog_indexing") == pytest.approx(0.06)
    assert engagement_time(STAGES, t_command=0.01) == pytest.approx(0.0542)
    with pytest.raises(ValueError, match="not reached"):
        engagement_time(STAGES[:-1])
    with pytest.raises(ValueError, match="must be a dict"):
        engagement_time([{"name": "engaged"}])


def test_stage_window():
    assert stage_window(STAGES, "cone", "blocking") == (0.009, 0.05)
    with pytest.raises(ValueError, match="none of the stages"):
        stage_window(STAGES, "nope")


def test_reduced_inertia_and_impulse():
    assert reduced_inertia(2.0, 3.0) == pytest.approx(1.2)
    assert reduced_inertia(2.0, np.inf) == pytest.approx(2.0)
    assert np.allclose(reduced_inertia([1.0, 4.0], [1.0, 4.0]), [0.5, 2.0])
    # plastic impact: momentum conserved, common speed, impulse J_eff * dw on each side
    J1, J2, w1, w2 = 0.004, 0.02, 120.0, 100.0
    w = (J1 * w1 + J2 * w2) / (J1 + J2)
    j = reduced_inertia(J1, J2)
    assert lockup_impulse(j, w1 - w2) == pytest.approx(J1 * (w1 - w), rel=1e-12)
    assert lockup_impulse(j, w1 - w2) == pytest.approx(J2 * (w - w2), rel=1e-12)
    lost = 0.5 * J1 * w1**2 + 0.5 * J2 * w2**2 - 0.5 * (J1 + J2) * w**2
    assert 0.5 * j * (w1 - w2) ** 2 == pytest.approx(lost, rel=1e-9)
    with pytest.raises(ValueError):
        reduced_inertia(0.0, 1.0)


# --------------------------------------------------------------------------- force, jerk

def test_second_bump_ratio():
    t = np.linspace(0, 0.1, 10001)
    F = np.where(t < 0.05, 900.0, 0.0) + 250.0 * np.exp(-(((t - 0.07) / 0.001) ** 2))
    F[::7] *= -1.0  # the sign does not matter, |F| is used
    r = second_bump_ratio(t, F, (0.01, 0.05), (0.06, 0.08))
    assert r == pytest.approx(250.0 / 900.0, rel=1e-3)
    assert r <= 1 / 3
    with pytest.raises(ValueError, match="beyond the data"):
        second_bump_ratio(t, F, (0.01, 0.05), (0.06, 0.2))
    with pytest.raises(ValueError, match="zero throughout"):
        second_bump_ratio(t, np.zeros_like(t), (0.01, 0.05), (0.06, 0.08))


def test_jerk_of_smooth_motion_with_solver_noise():
    t = solver_grid(0.0, 2.0, dt=1e-4, events=(0.5,))
    A, f = 0.2, 1.0  # m/s, Hz: jerk amplitude A (2 pi f)^2
    rng = np.random.default_rng(1)
    v = 10.0 + 1.5 * t + A * np.sin(2 * np.pi * f * t) + 1e-4 * rng.standard_normal(t.size)
    res = jerk(t, v)
    exact = -A * (2 * np.pi * f) ** 2 * np.sin(2 * np.pi * f * res.t_s)
    inner = (res.t_s > 0.2) & (res.t_s < 1.8)  # away from the documented edge transients
    assert np.max(np.abs(res.jerk_m_s3[inner] - exact[inner])) < 0.02 * A * (2 * np.pi * f) ** 2
    assert res.peak_m_s3 == pytest.approx(A * (2 * np.pi * f) ** 2, rel=0.05)
    # raw double differentiation of the same samples is dominated by noise
    tu, vu = resample_uniform(t, v, 1000.0)
    raw = np.gradient(np.gradient(vu, tu), tu)
    assert np.max(np.abs(raw)) > 10 * res.peak_m_s3


# --------------------------------------------------------------------------- divergence

def test_divergence_recovers_an_exponential_rate_and_its_horizon():
    t = np.linspace(0.0, 0.1, 10001)
    lam, d0, level = 300.0, 1e-8, 1e-3
    a = np.column_stack([np.sin(2 * np.pi * 1e3 * t), np.cos(2 * np.pi * 700 * t)])
    b = a + d0 * np.exp(lam * t)[:, None] * np.array([1.0, 0.5])
    div = metrics.divergence(t, a, t, b, 0.0, 0.1, level)
    assert div.lyapunov_1_s == pytest.approx(lam, rel=1e-3)
    assert div.horizon_s == pytest.approx(np.log(level / d0) / lam, abs=2e-5)


def test_divergence_of_identical_runs_has_no_horizon():
    t = np.linspace(0.0, 0.1, 1001)
    a = np.sin(2 * np.pi * 50 * t)[:, None]
    div = metrics.divergence(t, a, t, a.copy(), 0.0, 0.1, 1e-6)
    assert div.horizon_s == np.inf and abs(div.lyapunov_1_s) < 1e-6


def test_divergence_rejects_a_non_positive_level():
    t = np.linspace(0.0, 0.1, 101)
    with pytest.raises(ValueError, match="level"):
        metrics.divergence(t, t, t, t, 0.0, 0.1, 0.0)
