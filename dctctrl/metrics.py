"""Measures of a synchronizer engagement: clonk, spectra, engagement time, impulse, jerk.

Every measure is a plain function on numpy arrays and is defined here once, so
the optimiser's objective, the sweeps and the evaluation all call the same code.
The module sits on the lowest floor: it imports only numpy and scipy.

Conventions
-----------
* Time ``t`` in s, speeds in rad/s (or m/s for the vehicle), forces in N,
  inertias in kg m^2, frequencies in Hz.
* Solver output is accepted as it comes: non-uniform time steps, and an event
  time written twice (end of one stage, start of the next). :func:`resample_uniform`
  drops a repeated time keeping the *last* sample, i.e. the state after the event
  (right-continuous signals), and interpolates linearly onto a uniform grid.
* Signal-processing functions that take a window raise :class:`ValueError` when
  the window leaves the data or the sampling cannot resolve the band, rather than
  silently returning a number computed from padding.

The clonk metric (brief, section 4)
-----------------------------------
For each propeller-shaft element speed over ``[t_lockup, t_lockup + window]``:

1. remove the rigid-body motion, ``w_i - r_i * w_rigid`` (:func:`remove_rigid_body`);
2. resample uniformly at ``fs`` (:func:`resample_uniform`);
3. band-pass 300-5000 Hz with a zero-phase Butterworth: ``scipy.signal.butter``
   of ``order`` in second-order sections, applied forward and backward by
   ``scipy.signal.sosfiltfilt``;
4. take the RMS over the window.

The forward-backward pass squares the magnitude response: the Butterworth -3 dB
band edges become -6 dB, i.e. a sinusoid exactly at 300 Hz or 5000 Hz keeps half
its amplitude, and the roll-off is that of a filter of twice the order. Inside
the band the gain is 1 and the phase 0.

*Edge effects.* The filter runs on the window only (data before lock-up belongs
to the synchronization and must not leak into the metric). The window is
extended at both ends by odd reflection (``padtype="odd"``) over three periods of
the lower band edge, which continues value and slope, so a slow residual
(shuffle, an imperfect rigid-body ratio, a ramp) produces no step and is
rejected as well as in steady state. What remains is a transient of a few ms at
each end. Measured on sinusoids of every phase in a 100 ms window at 100 kHz:
an in-band (1 kHz) sinusoid of amplitude A gives ``A/sqrt(2)`` within 0.5 %,
and the error grows as 1/window (about 2 % at 20 ms, 5 % at 10 ms); a 50 Hz
sinusoid leaks less than 0.2 % of A and a 5.5 Hz one less than 1e-4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The clonk band [Hz]: high-frequency elasto-acoustic response (paper, section 1).
CLONK_BAND_HZ = (300.0, 5000.0)
#: Length of the post-lockup window of the clonk metric [s] (brief, section 4).
CLONK_WINDOW_S = 0.1
#: Butterworth order of the clonk band-pass (per pass; the zero-phase filter doubles it).
CLONK_ORDER = 4
#: Highest resampling rate chosen by default [Hz].
FS_MAX_HZ = 100e3


# --------------------------------------------------------------------------- sampling

def _as_time(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"t must be a 1-D array of at least 2 samples, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t contains non-finite values")
    if np.any(np.diff(t) < 0):
        i = int(np.argmax(np.diff(t) < 0))
        raise ValueError(f"t must be non-decreasing; t[{i + 1}] = {t[i + 1]:g} s < t[{i}] = {t[i]:g} s")
    return t


def _samples(t: np.ndarray, y, name: str = "y") -> np.ndarray:
    y = np.asarray(y, dtype=float)
    if y.ndim not in (1, 2) or y.shape[0] != t.size:
        raise ValueError(f"{name} must have shape ({t.size},) or ({t.size}, channels), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise ValueError(f"{name} contains non-finite values")
    return y


def _drop_repeated(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the last sample of each run of equal times (the state after an event)."""
    keep = np.r_[t[1:] != t[:-1], True]
    t, y = t[keep], y[keep]
    if t.size < 2:
        raise ValueError("fewer than 2 distinct sample times")
    return t, y


def _interp(t: np.ndarray, y: np.ndarray, tu: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``y`` (n,) or (n, k) at ``tu``, inside ``[t[0], t[-1]]``."""
    i = np.clip(np.searchsorted(t, tu, side="right") - 1, 0, t.size - 2)
    w = (tu - t[i]) / (t[i + 1] - t[i])
    if y.ndim == 2:
        w = w[:, None]
    return y[i] * (1.0 - w) + y[i + 1] * w


def _check_span(t: np.ndarray, t_start: float, t_end: float, what: str) -> None:
    tol = 1e-9 * max(1.0, abs(t[0]), abs(t[-1]))
    if not (np.isfinite(t_start) and np.isfinite(t_end)) or t_end <= t_start:
        raise ValueError(f"{what}: empty or non-finite window [{t_start:g}, {t_end:g}] s")
    if t_start < t[0] - tol or t_end > t[-1] + tol:
        raise ValueError(
            f"{what}: window [{t_start:.6g}, {t_end:.6g}] s extends beyond the data "
            f"[{t[0]:.6g}, {t[-1]:.6g}] s; simulate longer after lock-up or shorten the window")


def _median_rate(t: np.ndarray, t_start: float, t_end: float) -> float:
    """1 / median time step of the samples in ``[t_start, t_end]`` (plus the bracketing ones) [Hz]."""
    lo = max(int(np.searchsorted(t, t_start, side="right")) - 1, 0)
    hi = min(int(np.searchsorted(t, t_end, side="left")) + 1, t.size)
    return 1.0 / float(np.median(np.diff(t[lo:hi])))


def resample_uniform(t, y, fs: float, t_start: float | None = None, t_end: float | None = None):
    """Linear interpolation of solver samples onto a uniform grid.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times [s], non-decreasing; may be non-uniform (adaptive solver
        steps). A time that repeats (an event written at the end of one stage
        and the start of the next) is kept once, with its *last* sample.
    y : array_like, shape (n,) or (n, k)
        Samples, one row per time, one column per channel.
    fs : float
        Sampling rate of the uniform grid [Hz].
    t_start, t_end : float, optional
        Span of the grid [s]; default the whole data. It must lie inside the data.

    Returns
    -------
    t_uniform : ndarray, shape (m,)
        ``t_start + k / fs`` for ``k = 0 .. floor((t_end - t_start) fs)``.
    y_uniform : ndarray, shape (m,) or (m, k)
        Interpolated samples.

    Raises
    ------
    ValueError
        Decreasing or non-finite times, mismatched shapes, ``fs <= 0``, or a span
        outside the data.
    """
    t = _as_time(t)
    y = _samples(t, y)
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be a positive sampling rate in Hz, got {fs!r}")
    t, y = _drop_repeated(t, y)
    t_start = t[0] if t_start is None else float(t_start)
    t_end = t[-1] if t_end is None else float(t_end)
    _check_span(t, t_start, t_end, "resample_uniform")
    m = int(np.floor((t_end - t_start) * fs * (1.0 + 1e-12) + 1e-9)) + 1
    tu = t_start + np.arange(m) / fs
    return tu, _interp(t, y, np.clip(tu, t[0], t[-1]))


# --------------------------------------------------------------------------- rigid body

def remove_rigid_body(speeds, rigid_speed, ratios) -> np.ndarray:
    """Subtract the rigid-body motion from body speeds.

    Parameters
    ----------
    speeds : array_like, shape (n, k) or (n,)
        Speeds of ``k`` bodies [rad/s] at ``n`` times.
    rigid_speed : array_like, shape (n,)
        Speed of the rigid-body coordinate [rad/s], e.g. the wheel speed when
        ``ratios`` is :func:`dctctrl.linear.rigid_body_pattern` (scaled to unit
        wheel speed), or :func:`rigid_body_speed`.
    ratios : array_like, shape (k,) or scalar
        Each body's speed in the rigid-body motion per unit ``rigid_speed`` [-].

    Returns
    -------
    ndarray, same shape as ``speeds``
        ``speeds - rigid_speed[:, None] * ratios`` [rad/s].
    """
    speeds = np.asarray(speeds, dtype=float)
    rigid_speed = np.asarray(rigid_speed, dtype=float)
    ratios = np.atleast_1d(np.asarray(ratios, dtype=float))
    one = speeds.ndim == 1
    s = speeds[:, None] if one else speeds
    if s.ndim != 2:
        raise ValueError(f"speeds must have shape (n, k) or (n,), got {speeds.shape}")
    if rigid_speed.shape != (s.shape[0],):
        raise ValueError(f"rigid_speed must have shape ({s.shape[0]},), got {rigid_speed.shape}")
    if ratios.shape != (s.shape[1],):
        raise ValueError(f"ratios must have {s.shape[1]} entries (one per body), got {ratios.shape[0]}")
    out = s - rigid_speed[:, None] * ratios[None, :]
    return out[:, 0] if one else out


def rigid_body_speed(speeds, inertias, ratios) -> np.ndarray:
    """Rigid-body modal coordinate of a motion: the mass-orthogonal projection.

    ``w_rigid = (r^T J w) / (r^T J r)`` with ``J = diag(inertias)``. Elastic mode
    shapes are ``J``-orthogonal to the rigid-body shape ``r``, so a motion made of
    elastic modes alone has ``w_rigid = 0`` and :func:`remove_rigid_body` with this
    coordinate removes exactly the rigid-body part. Pass every body of the model
    (a subset gives only an approximation).

    Parameters
    ----------
    speeds : array_like, shape (n, k)
        Speeds of all ``k`` bodies [rad/s] (m/s for a translational body).
    inertias : array_like, shape (k,)
        Inertias [kg m^2] (masses [kg] for translational bodies).
    ratios : array_like, shape (k,)
        Rigid-body mode shape, each body's speed per unit rigid coordinate [-].

    Returns
    -------
    ndarray, shape (n,)
        Speed of the rigid-body coordinate [rad/s].
    """
    speeds = np.asarray(speeds, dtype=float)
    J = np.asarray(inertias, dtype=float)
    r = np.asarray(ratios, dtype=float)
    if speeds.ndim != 2 or J.shape != (speeds.shape[1],) or r.shape != J.shape:
        raise ValueError(f"need speeds (n, k) with inertias and ratios (k,), got {speeds.shape}, "
                         f"{J.shape}, {r.shape}")
    if np.any(J < 0) or not np.any(J * r * r > 0):
        raise ValueError("inertias must be non-negative and r^T J r positive")
    return speeds @ (J * r) / float(r @ (J * r))


# --------------------------------------------------------------------------- clonk

@dataclass(frozen=True)
class Clonk:
    """Result of :func:`clonk`.

    Attributes
    ----------
    elements_rad_s : list of float
        RMS of the band-passed, rigid-body-free speed of each propshaft element
        over the window [rad/s], in the order of the input columns.
    max_rad_s : float
        The largest of them [rad/s]: the clonk metric.
    window_s : float
        Window length after lock-up [s].
    band_hz : tuple of float
        Pass band [Hz].
    t_lockup_s : float
        Start of the window [s].
    fs_hz : float
        Resampling rate used [Hz].
    order : int
        Butterworth order per pass.
    """

    elements_rad_s: list[float]
    max_rad_s: float
    window_s: float
    band_hz: tuple[float, float]
    t_lockup_s: float = float("nan")
    fs_hz: float = float("nan")
    order: int = CLONK_ORDER


def _check_band(band, fs: float | None = None) -> tuple[float, float]:
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError):
        raise ValueError(f"band must be a pair (low, high) in Hz, got {band!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"band must satisfy 0 < low < high, got ({lo:g}, {hi:g}) Hz")
    if fs is not None and not hi < fs / 2:
        raise ValueError(f"fs = {fs:g} Hz is too low for the band up to {hi:g} Hz: "
                         f"the Nyquist frequency fs/2 must exceed it (use fs > {2 * hi:g} Hz)")
    return lo, hi


def default_fs(t, t_start: float, t_end: float, f_max: float) -> float:
    """Resampling rate chosen when none is given [Hz].

    ``max(20 f_max, min(1 / median dt, FS_MAX_HZ))``: the solver's own rate up to
    100 kHz, but never fewer than 20 samples per period of ``f_max``, where the
    Butterworth design by bilinear transform is within 1 % of its analog
    prototype.
    """
    rate = _median_rate(np.unique(np.asarray(t, dtype=float)), t_start, t_end)
    return float(max(20.0 * f_max, min(rate, FS_MAX_HZ)))


def bandpass(y, fs: float, band=CLONK_BAND_HZ, order: int = CLONK_ORDER) -> np.ndarray:
    """Zero-phase Butterworth band-pass of uniformly sampled data, as in the clonk metric.

    Parameters
    ----------
    y : array_like, shape (m,) or (m, k)
        Uniform samples, filtered along axis 0.
    fs : float
        Sampling rate [Hz].
    band : (float, float)
        -3 dB edges of each pass [Hz]; -6 dB after the forward-backward pass.
    order : int
        Butterworth order per pass.

    Returns
    -------
    ndarray, same shape as ``y``
        Filtered samples, odd-extended at both ends over three periods of the lower
        edge (capped at the data length) to keep edge transients small.
    """
    from scipy import signal  # scipy.signal is imported on use: it takes over half a second

    lo, hi = _check_band(band, fs)
    y = np.asarray(y, dtype=float)
    if y.shape[0] < 2:
        raise ValueError("need at least 2 samples to filter")
    sos = signal.butter(int(order), (lo, hi), btype="bandpass", fs=fs, output="sos")
    padlen = int(min(y.shape[0] - 1, np.ceil(3.0 * fs / lo)))
    return signal.sosfiltfilt(sos, y, axis=0, padtype="odd", padlen=padlen)


def clonk(t, speeds, rigid_speed, ratios, t_lockup: float, window: float = CLONK_WINDOW_S,
          band=CLONK_BAND_HZ, order: int = CLONK_ORDER, fs: float | None = None) -> Clonk:
    """The clonk metric: band-passed RMS of each propshaft element speed after lock-up.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times [s] (solver output: non-uniform, repeated event times allowed).
    speeds : array_like, shape (n, k) or (n,)
        Propshaft element speeds [rad/s].
    rigid_speed : array_like, shape (n,)
        Speed of the rigid-body coordinate [rad/s] (see :func:`remove_rigid_body`).
    ratios : array_like, shape (k,)
        Rigid-body speed ratio of each element to ``rigid_speed`` [-].
    t_lockup : float
        Lock-up (full engagement) time [s]; the window starts here.
    window : float
        Window length [s]; 0.1 s by default (brief, section 4).
    band : (float, float)
        Pass band [Hz]; 300-5000 Hz by default.
    order : int
        Butterworth order per pass (see :func:`bandpass`).
    fs : float, optional
        Resampling rate [Hz]; default :func:`default_fs` (100 kHz for the clonk
        band).

    Returns
    -------
    Clonk
        RMS of every element and their maximum [rad/s].

    Raises
    ------
    ValueError
        If the window extends beyond the data, ``fs`` does not exceed twice the
        upper band edge (Nyquist), the data in the window are sampled too coarsely
        to resolve the band (median step above ``1 / (2 band[1])``), or the shapes
        do not match.

    Notes
    -----
    Edge effects of the zero-phase filter are discussed in the module docstring:
    within 0.5 % for an in-band sinusoid over the default 100 ms window.
    """
    t = _as_time(t)
    s = remove_rigid_body(_samples(t, speeds, "speeds"), _samples(t, rigid_speed, "rigid_speed"), ratios)
    t_lockup, window = float(t_lockup), float(window)
    if not (np.isfinite(window) and window > 0):
        raise ValueError(f"window must be a positive duration in s, got {window!r}")
    t_end = t_lockup + window
    _check_span(t, t_lockup, t_end, "clonk")
    lo, hi = _check_band(band)
    rate = _median_rate(np.unique(t), t_lockup, t_end)
    if rate <= 2.0 * hi:
        raise ValueError(f"clonk: the data after lock-up are sampled at about {rate:.4g} Hz (median step), "
                         f"too coarse to resolve the band up to {hi:g} Hz; write the solver output "
                         f"at least every {1.0 / (20.0 * hi):.3g} s")
    fs = default_fs(t, t_lockup, t_end, hi) if fs is None else float(fs)
    _check_band((lo, hi), fs)
    _, su = resample_uniform(t, s, fs, t_lockup, t_end)
    yf = bandpass(su, fs, (lo, hi), order)
    rms = np.sqrt(np.mean(yf**2, axis=0))
    elements = [float(v) for v in np.atleast_1d(rms)]
    return Clonk(elements, max(elements), window, (lo, hi), t_lockup, fs, int(order))


# --------------------------------------------------------------------------- spectra

def amplitude_spectrum(t, y, t_start: float, window: float, fs: float | None = None,
                       detrend: bool = True, nfft: int | None = None):
    """Single-sided amplitude spectrum over a window (the paper's Figs. 4 and 5).

    The data in ``[t_start, t_start + window)`` are resampled to
    ``N = round(window fs)`` uniform samples, optionally detrended (least-squares
    line removed), multiplied by a periodic Hann window ``w`` and transformed.
    The amplitude is corrected for the window's coherent gain,
    ``A_k = 2 |X_k| / sum(w)`` (``|X_k| / sum(w)`` at 0 Hz and Nyquist), with
    ``sum(w) = N / 2``: a sinusoid of amplitude ``A`` on a frequency bin appears as
    ``A``. Between bins the Hann peak reads low by up to 15 % (scalloping, -1.42 dB);
    zero-padding with ``nfft > N`` interpolates the spectrum and reduces that
    (under 1 % for ``nfft >= 4 N``) without changing the resolution, which is
    ``1 / window`` (main lobe 4 / window wide).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times [s].
    y : array_like, shape (n,) or (n, k)
        Signal(s), e.g. rigid-body-free propshaft element speeds [rad/s].
    t_start : float
        Start of the window [s], e.g. the lock-up time.
    window : float
        Window length [s].
    fs : float, optional
        Resampling rate [Hz]; default ``min(1 / median dt, 100 kHz)``.
    detrend : bool
        Remove a least-squares line first (residual rigid-body drift), default true.
    nfft : int, optional
        FFT length, ``>= N``; default ``N``.

    Returns
    -------
    f_hz : ndarray, shape (nfft // 2 + 1,)
        Frequencies [Hz].
    amplitude : ndarray, shape (nfft // 2 + 1,) or (nfft // 2 + 1, k)
        Amplitude in the units of ``y``.

    Raises
    ------
    ValueError
        Window beyond the data, or fewer than 4 samples in it.
    """
    from scipy import signal

    t = _as_time(t)
    y = _samples(t, y)
    t_start, window = float(t_start), float(window)
    if not (np.isfinite(window) and window > 0):
        raise ValueError(f"window must be a positive duration in s, got {window!r}")
    _check_span(t, t_start, t_start + window, "amplitude_spectrum")
    tt, yy = _drop_repeated(t, y)
    if fs is None:
        fs = min(_median_rate(tt, t_start, t_start + window), FS_MAX_HZ)
    fs = float(fs)
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be a positive sampling rate in Hz, got {fs!r}")
    N = int(round(window * fs))
    if N < 4:
        raise ValueError(f"amplitude_spectrum: only {N} samples in a {window:g} s window at {fs:g} Hz")
    tu = t_start + np.arange(N) / fs
    yu = _interp(tt, yy, np.clip(tu, tt[0], tt[-1]))
    if detrend:
        yu = signal.detrend(yu, axis=0, type="linear")
    nfft = N if nfft is None else int(nfft)
    if nfft < N:
        raise ValueError(f"nfft = {nfft} is shorter than the {N} samples in the window")
    w = signal.get_window("hann", N)  # periodic (DFT-even) Hann
    ww = w[:, None] if yu.ndim == 2 else w
    X = np.fft.rfft(yu * ww, n=nfft, axis=0)
    amp = np.abs(X) * (2.0 / w.sum())
    amp[0] /= 2.0
    if nfft % 2 == 0:
        amp[-1] /= 2.0
    return np.fft.rfftfreq(nfft, d=1.0 / fs), amp


def band_energy(f_hz, amplitude, band) -> np.ndarray | float:
    """Sum of squared amplitudes in a band, ``sum A_k**2`` for ``band[0] <= f_k <= band[1]``.

    A relative measure for comparing two spectra computed with the *same* window
    length, sampling rate and ``nfft`` (e.g. the 1-3 kHz content of the two model
    variants). It is not a calibrated power: a Hann-windowed sinusoid of
    amplitude ``A`` on a bin contributes ``1.5 A**2`` (main lobe ``1, 1/2, 1/2``),
    and zero-padding multiplies the sum by about ``nfft / N``.

    Parameters
    ----------
    f_hz : array_like, shape (m,)
        Frequencies [Hz] from :func:`amplitude_spectrum`.
    amplitude : array_like, shape (m,) or (m, k)
        Amplitudes (units of the signal).
    band : (float, float)
        Inclusive band [Hz].

    Returns
    -------
    float or ndarray, shape (k,)
        In the squared units of the signal.
    """
    f = np.asarray(f_hz, dtype=float)
    a = np.asarray(amplitude, dtype=float)
    if f.ndim != 1 or a.shape[0] != f.size:
        raise ValueError(f"amplitude must have {f.size} rows to match f_hz, got shape {a.shape}")
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError):
        raise ValueError(f"band must be a pair (low, high) in Hz, got {band!r}") from None
    if not lo <= hi:
        raise ValueError(f"band must satisfy low <= high, got ({lo:g}, {hi:g}) Hz")
    sel = (f >= lo) & (f <= hi)
    e = np.sum(a[sel] ** 2, axis=0)
    return float(e) if np.ndim(e) == 0 else e


# --------------------------------------------------------------------------- stages and impulse

def _stage_fields(stage, i: int) -> tuple[str, float, float]:
    try:
        return str(stage["name"]), float(stage["start_s"]), float(stage["end_s"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"stage {i} must be a dict with 'name', 'start_s' and 'end_s', got {stage!r}") from None


def engagement_time(stages, final_stage: str = "engaged", t_command: float = 0.0) -> float:
    """Engagement time: from the pressure command to full engagement (lock-up) [s].

    Parameters
    ----------
    stages : list of dict
        The stage record of a simulation, in time order, each
        ``{"name": str, "start_s": float, "end_s": float}``.
    final_stage : str
        Name of the stage that begins at lock-up (the sleeve traps the gear).
    t_command : float
        Time of the pressure command [s]; 0 by default.

    Returns
    -------
    float
        ``start_s`` of the first stage named ``final_stage``, minus ``t_command`` [s].

    Raises
    ------
    ValueError
        If no stage of that name was reached, or a stage record is malformed.
    """
    names = []
    for i, st in enumerate(stages):
        name, start, _ = _stage_fields(st, i)
        names.append(name)
        if name == final_stage:
            if not np.isfinite(start):
                raise ValueError(f"stage {final_stage!r} has a non-finite start time")
            return start - float(t_command)
    raise ValueError(f"engagement not reached: no stage {final_stage!r} among {names}")


def stage_window(stages, *names: str) -> tuple[float, float]:
    """Time span covered by the named stages: start of the first to end of the last [s].

    E.g. ``stage_window(stages, "cone", "blocking")`` for the synchronization
    phase of :func:`second_bump_ratio`.

    Raises
    ------
    ValueError
        If none of the names occurs.
    """
    spans = [(a, b) for i, st in enumerate(stages) for n, a, b in [_stage_fields(st, i)] if n in names]
    if not spans:
        raise ValueError(f"none of the stages {list(names)} occurs in "
                         f"{[_stage_fields(st, i)[0] for i, st in enumerate(stages)]}")
    return min(a for a, _ in spans), max(b for _, b in spans)


def reduced_inertia(j1, j2):
    """Reduced inertia of two bodies, ``J1 J2 / (J1 + J2)`` [kg m^2].

    Both inertias must be referred to the same shaft (multiply by the square of
    the speed ratio to refer one side to the other). Accepts arrays; one infinite
    inertia (a side held at constant speed) gives the other.
    """
    j1 = np.asarray(j1, dtype=float)
    j2 = np.asarray(j2, dtype=float)
    if np.any(j1 <= 0) or np.any(j2 <= 0):
        raise ValueError("inertias must be positive")
    with np.errstate(invalid="ignore", divide="ignore"):
        j = np.where(np.isinf(j1), j2, np.where(np.isinf(j2), j1, j1 * j2 / (j1 + j2)))
    return float(j) if j.ndim == 0 else j


def lockup_impulse(j_eff, delta_omega):
    """Angular impulse of the lock-up impact, ``j_eff * delta_omega`` [N m s].

    At full engagement the sleeve traps the gear: a plastic (perfectly inelastic)
    impact of the gear side and the hub side, after which both turn at one speed.
    Over the impact the elastic and external torques stay finite, so only the two
    inertias take part; with ``j_eff = J1 J2 / (J1 + J2)`` (:func:`reduced_inertia`)
    and the slip speed ``delta_omega = w1 - w2`` just before it, each side receives
    the impulse ``j_eff * delta_omega`` (opposite signs) and the kinetic energy
    ``j_eff * delta_omega**2 / 2`` is lost. This is the solver-independent value of
    the quantity the paper computes numerically (its section 4.1).

    Parameters
    ----------
    j_eff : float or array_like
        Reduced inertia [kg m^2].
    delta_omega : float or array_like
        Slip speed at lock-up [rad/s], both sides referred to the same shaft.

    Returns
    -------
    float or ndarray
        Angular impulse [N m s], signed like ``delta_omega``.
    """
    j = np.asarray(j_eff, dtype=float)
    if np.any(j < 0):
        raise ValueError("j_eff must be non-negative")
    out = j * np.asarray(delta_omega, dtype=float)
    return float(out) if out.ndim == 0 else out


# --------------------------------------------------------------------------- force and jerk

def _peak_abs(t: np.ndarray, y: np.ndarray, span, what: str) -> float:
    try:
        a, b = (float(v) for v in span)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a pair (start_s, end_s), got {span!r}") from None
    _check_span(t, a, b, what)
    inside = y[(t >= a) & (t <= b)]
    edges = _interp(t, y, np.clip(np.array([a, b]), t[0], t[-1]))
    return float(np.max(np.abs(np.concatenate([inside, edges]))))


def second_bump_ratio(t, axial_force, sync_window, indexing_window) -> float:
    """Second-bump ratio: peak axial force in dog indexing over peak in synchronization.

    ``max |F|`` over ``indexing_window`` divided by ``max |F|`` over
    ``sync_window`` (the cone phase, while the blocker ring holds the sleeve).
    Peaks rather than means on both sides: the criterion concerns the force
    spike the shift actuator and the driver feel when the sleeve meets the gear's
    dog teeth, against the plateau force that synchronizes. The usual industry
    target is a ratio of at most 1/3. Window edges are included by linear
    interpolation, so a window shorter than a time step still has a value.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times [s].
    axial_force : array_like, shape (n,)
        Sleeve axial force [N], e.g. chamfer or cone contact force.
    sync_window, indexing_window : (float, float)
        Spans [s] of the two phases, e.g. from :func:`stage_window`.

    Returns
    -------
    float
        The ratio [-].

    Raises
    ------
    ValueError
        Windows outside the data, or no force during synchronization.
    """
    t = _as_time(t)
    F = _samples(t, axial_force, "axial_force")
    if F.ndim != 1:
        raise ValueError(f"axial_force must be 1-D, got shape {F.shape}")
    t, F = _drop_repeated(t, F)
    f_sync = _peak_abs(t, F, sync_window, "sync_window")
    f_index = _peak_abs(t, F, indexing_window, "indexing_window")
    if f_sync <= 0:
        raise ValueError("second_bump_ratio: the axial force is zero throughout the synchronization window")
    return f_index / f_sync


@dataclass(frozen=True)
class Jerk:
    """Result of :func:`jerk`.

    Attributes
    ----------
    peak_m_s3 : float
        Peak absolute jerk [m/s^3].
    t_s : ndarray
        Uniform time grid [s].
    jerk_m_s3 : ndarray
        Jerk [m/s^3].
    acceleration_m_s2 : ndarray
        Low-passed acceleration [m/s^2].
    cutoff_hz : float
        Low-pass -3 dB frequency of each pass [Hz].
    """

    peak_m_s3: float
    t_s: np.ndarray
    jerk_m_s3: np.ndarray
    acceleration_m_s2: np.ndarray
    cutoff_hz: float


def jerk(t, vehicle_speed_m_s, cutoff_hz: float = 10.0, order: int = 2, fs: float | None = None) -> Jerk:
    """Vehicle jerk, the derivative of a low-passed acceleration.

    Differentiating solver output twice amplifies its step-to-step noise, so:
    resample uniformly at ``fs``, differentiate the speed (central differences),
    low-pass the acceleration with a zero-phase Butterworth of ``order`` at
    ``cutoff_hz`` (``sosfiltfilt``: magnitude ``|H|**2``, -6 dB at the cutoff,
    no phase lag), and differentiate again. The 10 Hz default keeps the shuffle
    mode (5.5 Hz) and other ride-comfort content and removes the driveline's
    high-frequency modes, which the occupants do not feel as jerk. The first and
    last ``1 / cutoff_hz`` of the signal carry filter edge transients (odd
    extension keeps a linear trend exact).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times [s].
    vehicle_speed_m_s : array_like, shape (n,)
        Vehicle speed [m/s] (wheel speed times rolling radius).
    cutoff_hz : float
        Low-pass cutoff [Hz].
    order : int
        Butterworth order per pass.
    fs : float, optional
        Resampling rate [Hz]; default ``max(20 cutoff, min(1 / median dt, 100 cutoff))``.

    Returns
    -------
    Jerk
        Peak absolute jerk and the signals.
    """
    from scipy import signal

    t = _as_time(t)
    v = _samples(t, vehicle_speed_m_s, "vehicle_speed_m_s")
    if v.ndim != 1:
        raise ValueError(f"vehicle_speed_m_s must be 1-D, got shape {v.shape}")
    cutoff_hz = float(cutoff_hz)
    if not (np.isfinite(cutoff_hz) and cutoff_hz > 0):
        raise ValueError(f"cutoff_hz must be positive, got {cutoff_hz!r}")
    tt, _ = _drop_repeated(t, v)
    if fs is None:
        fs = max(20.0 * cutoff_hz, min(_median_rate(tt, tt[0], tt[-1]), 100.0 * cutoff_hz))
    fs = float(fs)
    if not cutoff_hz < fs / 2:
        raise ValueError(f"fs = {fs:g} Hz is too low for a {cutoff_hz:g} Hz cutoff (Nyquist)")
    tu, vu = resample_uniform(t, v, fs)
    if tu.size < 3:
        raise ValueError("jerk: fewer than 3 samples after resampling")
    a = np.gradient(vu, 1.0 / fs)
    sos = signal.butter(int(order), cutoff_hz, btype="lowpass", fs=fs, output="sos")
    padlen = int(min(a.size - 1, np.ceil(fs / cutoff_hz)))
    af = signal.sosfiltfilt(sos, a, padtype="odd", padlen=padlen)
    j = np.gradient(af, 1.0 / fs)
    return Jerk(float(np.max(np.abs(j))), tu, j, af, cutoff_hz)


# --------------------------------------------------------------------------- predictability

@dataclass(frozen=True)
class Divergence:
    """How fast two neighbouring trajectories separate (:func:`divergence`).

    Attributes
    ----------
    lyapunov_1_s : float
        Finite-time Lyapunov exponent [1/s]: slope of ``log`` of the distance
        envelope over the fit span. Positive: nearby runs separate exponentially.
    horizon_s : float
        Time after ``t_start`` at which the distance first reaches ``level`` [s];
        ``inf`` if it never does within the window.
    fit_span_s : tuple of float
        Span of the fit, relative to ``t_start`` [s].
    t_s : ndarray
        Uniform times from ``t_start`` [s].
    distance : ndarray
        Largest absolute difference over the channels at each time (signal units).
    """

    lyapunov_1_s: float
    horizon_s: float
    fit_span_s: tuple
    t_s: np.ndarray
    distance: np.ndarray


def divergence(t_a, y_a, t_b, y_b, t_start: float, window: float, level: float,
               fs: float = FS_MAX_HZ) -> Divergence:
    """Separation of two runs that started a hair apart: growth rate and predictability horizon.

    Both runs are resampled onto one uniform grid over ``[t_start, t_start + window]``
    (:func:`resample_uniform`); the distance is the largest ``|y_a - y_b|`` over the
    channels and its envelope the running maximum. The exponent is the
    least-squares slope of ``log(envelope)`` from ``t_start`` to the horizon (the
    first time the envelope reaches ``level``), or over the whole window if it
    never does. A chaotic response gives a positive exponent and a finite horizon:
    beyond it no solver tolerance fixes the trajectory, only statistics over
    neighbouring runs are reproducible.

    Parameters
    ----------
    t_a, t_b : array_like, shape (n_a,), (n_b,)
        Sample times of each run [s].
    y_a, y_b : array_like, shape (n_a, k), (n_b, k)
        The same ``k`` channels of each run (e.g. element speeds, rad/s).
    t_start, window : float
        Start and length of the comparison [s].
    level : float
        Distance that ends predictability (signal units, > 0), e.g. 5 % of the
        clonk RMS.
    fs : float
        Resampling rate [Hz].
    """
    if not (np.isfinite(level) and level > 0):
        raise ValueError(f"level must be positive, got {level!r}")
    if not (np.isfinite(window) and window > 0):
        raise ValueError(f"window must be positive, got {window!r}")
    tu, a = resample_uniform(t_a, y_a, fs, t_start, t_start + window)
    _, b = resample_uniform(t_b, y_b, fs, t_start, t_start + window)
    d = np.abs(a - b)
    d = d.max(axis=1) if d.ndim == 2 else d
    env = np.maximum.accumulate(d)
    reached = np.nonzero(env >= level)[0]
    end = int(reached[0]) if reached.size else env.size - 1
    horizon = float(tu[end] - t_start) if reached.size else float("inf")
    sel = slice(0, max(end, 1) + 1)
    # a zero distance (identical runs) carries no rate: floor it at the double-precision round-off
    floor = np.finfo(float).eps * max(float(np.max(np.abs(a))), 1e-300)
    slope = np.polyfit(tu[sel] - t_start, np.log(np.maximum(env[sel], floor)), 1)[0]
    return Divergence(float(slope), horizon, (0.0, float(tu[sel][-1] - t_start)), tu - t_start, d)
