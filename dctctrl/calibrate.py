"""Fit chosen parameters to target modal data (frequencies, optional damping ratios).

Least squares in log-parameters within the bounds declared in
:mod:`dctctrl.params`, with *exact* eigenvalue sensitivities: for the state
matrix ``A(p)`` with right/left eigenvectors ``v``, ``w``::

    d(lambda)/dp_k = w^H (dA/dp_k) v / (w^H v)

where ``dA/dp`` is a CasADi jacobian of the assembled model. The residuals are

* ``log(f_model / f_target) / freq_tol`` for every target frequency;
* ``(zeta_model - zeta_target) / (damping_tol * zeta_target + 5e-4)`` times
  ``damping_weight`` where a target damping ratio is given;
* ``prior_weight * log(p / p_start)`` per fitted parameter (1/20 of that for
  damping coefficients, the least known values): a weak pull
  toward the literature start values, which keeps an under-determined fit
  (more parameters than targets) at physically plausible values.

**Source bounds.** A parameter file may state, in a value's comment, the range
its source allows: ``[source range LO..HI]`` (SI units of the field), e.g. a
shaft stiffness within a factor 3 of its geometric value ``G*pi*d^4/32/L``.
:func:`source_ranges` reads them and :func:`fit_bounds` intersects them with the
physical bounds of :mod:`dctctrl.params`, so the fit stays inside the sources.
A range written ``[source range LO..HI, may be left]`` is reported but not
enforced: the fit may leave it, and :func:`outside_source_notes` then tags the
value ``[fitted, outside source: <start>]`` with the Table 1 mode that forces it.

**Prior weight.** :func:`choose_prior_weight` applies a stated criterion: the
*largest* weight of :data:`PRIOR_GRID` (strongest pull toward the sources) at
which every target frequency (or a ``required`` number of them) is matched
within ``accuracy``, and every kept target (``keep``) within ``keep_accuracy``.

**Kept targets.** ``keep`` fits a second target set on another variant in the
same least squares: the backlash column is fitted with the no-backlash column
kept, so parameters both columns share (gear inertias, gearbox shafts) serve both.

Targets are matched to the elastic modes by :func:`match`: a target that names
its owner body takes that body's mode; the rest go in ascending order when the
counts agree, otherwise by the assignment minimising the log-frequency distance.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.linalg
from scipy.optimize import least_squares, linear_sum_assignment

from dctctrl import params as params_mod
from dctctrl.errors import InputError
from dctctrl.linear import elastic_indices, operating_point
from dctctrl.params import PowertrainParams
from dctctrl.powertrain import build

#: Parameters fitted by default: stiffnesses, the inertias Table 1 is sensitive to
#: (engine and flywheel, the gears, the wheel), and the damping of every elastic
#: element. The clutch-2 drag is left at its literature value: it sets the
#: synchronizer load during engagement.
DEFAULT_FIT = (
    "crank.k", "damper.k", "input_shaft_1.k", "output_shaft_1.k", "input_shaft_2.k", "output_shaft_2.k",
    "propshaft.k_element", "half_shaft.k", "tyre.k",
    "engine.J", "flywheel.J", "drum.J", "clutch2.J", "gear1.J_gear", "gear1.J_pinion", "gear2.J_gear",
    "gear2.J_pinion", "final_drive.J_gear", "differential.J", "hub.J", "propshaft.J_element",
    "crank.c", "damper.c", "input_shaft_1.c", "output_shaft_1.c", "input_shaft_2.c", "output_shaft_2.c",
    "propshaft.c_element", "half_shaft.c", "tyre.c",
)

#: Parameters that exist only in the backlash model (meshes, bearings, dog
#: teeth), and the gearbox inertias and shafts that the backlash modes share with
#: the no-backlash ones: fitted to the paper's backlash column after the
#: no-backlash fit, with the no-backlash column kept (``keep`` of :func:`calibrate`).
BACKLASH_FIT = tuple(
    [f"{g}.{k}" for g in ("gear1", "gear2")
     for k in ("mesh_k", "bearing_k", "bearing_mass_gear", "bearing_mass_pinion", "mesh_c", "bearing_c")]
    + [f"{s}.{k}" for s in ("sync1", "sync2") for k in ("spline_k", "spline_c")]
    + ["gear1.J_gear", "gear1.J_pinion", "gear2.J_gear", "gear2.J_pinion", "input_shaft_1.k", "output_shaft_1.k",
       "input_shaft_2.k", "output_shaft_2.k", "final_drive.J_gear", "clutch2.J", "drum.J"]
)


#: Residual losses :func:`calibrate` accepts (those of :func:`scipy.optimize.least_squares` with scale 1).
LOSSES = ("linear", "soft_l1", "cauchy")

#: Prior weights tried by :func:`choose_prior_weight`, strongest pull first (1 to 1e-4, 2 per decade).
PRIOR_GRID = tuple(10.0 ** (-k / 2) for k in range(9))

_NUMBER = r"[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?"
_SOURCE_RANGE = re.compile(rf"\[source range (?P<lo>{_NUMBER})\.\.(?P<hi>{_NUMBER})(?P<soft>, may be left)?\]")
#: Comment tag of a value the fit took outside its source range.
OUTSIDE_TAG = "[fitted, outside source:"


@dataclass(frozen=True)
class SourceRange:
    """The range a parameter's source allows (``[source range LO..HI]`` in its comment)."""

    lo: float
    hi: float
    soft: bool  # ``may be left``: reported, not enforced by the fit

    def contains(self, value: float, rtol: float = 1e-6) -> bool:
        return self.lo * (1 - rtol) <= value <= self.hi * (1 + rtol)


def _toml_lines(text: str):
    """Yield ``(line, section.key or None, match)`` for every line of TOML ``text`` (``match`` of a value line)."""
    section = None
    for line in text.splitlines():
        head = re.match(r"^\[(?P<name>[^\]]+)\]", line)
        if head:
            section = head.group("name").strip()
        m = None if head else _VALUE_LINE.match(line)
        yield line, (f"{section}.{m.group('key')}" if (m and section) else None), m


def _value_lines(text: str):
    """Yield ``(section.key, value text, comment)`` for every ``key = value`` line of TOML ``text``."""
    for _, name, m in _toml_lines(text):
        if name:
            yield name, m.group("value").strip(), (m.group("comment") or "")


def replace_values(text: str, names, line_for) -> str:
    """TOML ``text`` with the line of every ``section.key`` in ``names`` replaced by ``line_for(name, match)``.

    Every other line, comment and the layout are kept. Raises :class:`InputError` naming
    the fields the text does not have.
    """
    out, seen = [], set()
    for line, name, m in _toml_lines(text):
        if name in names:
            line = line_for(name, m)
            seen.add(name)
        out.append(line)
    missing = set(names) - seen
    if missing:
        raise InputError(f"cannot find {', '.join(sorted(missing))} in the parameter file")
    return "\n".join(out) + "\n"


def source_ranges(text: str, where: str = "<text>") -> dict[str, SourceRange]:
    """``{"section.field": SourceRange}`` for every value whose comment states ``[source range LO..HI]``.

    Raises
    ------
    InputError
        A range whose bounds are not ordered ``0 <= LO <= HI``.
    """
    out = {}
    for name, _, comment in _value_lines(text):
        m = _SOURCE_RANGE.search(comment)
        if m:
            lo, hi = float(m.group("lo")), float(m.group("hi"))
            if not 0 <= lo <= hi:
                raise InputError(f"{where}: {name}: source range {lo:g}..{hi:g} must satisfy 0 <= LO <= HI")
            out[name] = SourceRange(lo, hi, bool(m.group("soft")))
    return out


def fit_bounds(params: PowertrainParams, fit, ranges: dict[str, SourceRange] | None = None) -> dict:
    """``{name: (lo, hi)}`` of the fit: the physical bounds, narrowed to each enforced source range."""
    phys = params_mod.bounds(params)
    unknown = [n for n in fit if n not in phys]
    if unknown:
        raise InputError(f"unknown parameter(s) to fit: {', '.join(unknown)}")
    out = {}
    for n in fit:
        lo, hi = phys[n][:2]
        r = (ranges or {}).get(n)
        if r is not None and not r.soft:
            lo, hi = max(lo, r.lo), min(hi, r.hi)
            if lo > hi:
                raise InputError(f"{params.source}: {n}: source range {r.lo:g}..{r.hi:g} lies outside the "
                                 f"physical bounds {phys[n][0]:g}..{phys[n][1]:g}")
        out[n] = (lo, hi)
    return out


@dataclass(frozen=True)
class Target:
    frequency_hz: float
    damping_ratio: float | None  # fraction, not %
    owner: str | None = None  # body expected to carry the largest kinetic energy of the mode


def read_targets(path: str | Path) -> list[Target]:
    """Read target modes from CSV: ``frequency_hz``, optional ``damping_ratio`` (fraction) and ``owner``.

    ``owner`` names the body that should carry the largest modal kinetic energy;
    it pins the mode assignment where two modes lie close in frequency.

    Raises
    ------
    InputError
        Missing file or column, non-numeric, non-finite or non-positive values.
    """
    path = Path(path)
    try:
        rows = list(csv.DictReader(path.read_text(encoding="utf-8").splitlines(), skipinitialspace=True))
    except OSError as exc:
        raise InputError(f"{path}: cannot read targets file ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not a UTF-8 text file (byte {exc.start})") from None
    if not rows or "frequency_hz" not in rows[0]:
        raise InputError(f"{path}: targets CSV needs a header with column 'frequency_hz' (and optional 'damping_ratio')")
    targets = []
    for line, row in enumerate(rows, start=2):
        values = {}
        for col in ("frequency_hz", "damping_ratio"):
            text = (row.get(col) or "").strip()
            if col == "damping_ratio" and text == "":
                values[col] = None
                continue
            try:
                v = float(text)
            except ValueError:
                raise InputError(f"{path}: line {line}: {col} = {text!r} is not a number") from None
            if not math.isfinite(v) or v < 0 or (col == "frequency_hz" and v == 0):
                raise InputError(f"{path}: line {line}: {col} = {text} must be finite and positive")
            if col == "damping_ratio" and v >= 1:
                raise InputError(f"{path}: line {line}: damping_ratio = {text} must be a fraction below 1")
            values[col] = v
        owner = (row.get("owner") or "").strip() or None
        targets.append(Target(values["frequency_hz"], values["damping_ratio"], owner))
    return sorted(targets, key=lambda t: t.frequency_hz)


class ModalSensitivity:
    """Elastic eigenvalues of the linearised model and their exact parameter derivatives."""

    def __init__(self, params: PowertrainParams, fit: list[str], variant: str = "no-backlash"):
        self.model = build(params, variant)
        self.op = operating_point(self.model, params)
        m = self.model
        unknown = [name for name in fit if name not in m.p_names]
        if unknown:
            raise InputError(f"unknown parameter(s) to fit: {', '.join(unknown)}")
        self.fit_idx = [m.p_names.index(name) for name in fit]
        A = ca.jacobian(m.xdot_expr, m.x_sym)
        dA = ca.jacobian(ca.vec(A), m.p_sym[self.fit_idx])
        self._fn = ca.Function("A_dA", [m.x_sym, m.u_sym, m.p_sym], [A, dA])
        self._owner = [m.coordinate_of(b) for b in m.body_names]
        self._J = np.asarray(m.body_inertia(m.p0)).ravel()

    def p_full(self, values: np.ndarray) -> np.ndarray:
        p = self.op.p.copy()  # lash widths zero: every lash in contact
        p[self.fit_idx] = values
        return p

    def evaluate(self, values: np.ndarray):
        """Frequencies [Hz], damping ratios and their jacobians w.r.t. the fitted values."""
        A, dA = (np.asarray(v) for v in self._fn(self.op.x, self.op.u, self.p_full(values)))
        nx = A.shape[0]
        lam, wl, vr = scipy.linalg.eig(A, left=True, right=True)
        idx = elastic_indices(lam)
        lam_sel, w, v = lam[idx], wl[:, idx], vr[:, idx]
        dA = dA.reshape(nx, nx, -1, order="F")
        dlam = np.einsum("im,ijk,jm->mk", w.conj(), dA, v) / np.einsum("im,im->m", w.conj(), v)[:, None]
        mag = np.abs(lam_sel)
        freq = lam_sel.imag / (2 * np.pi)
        dfreq = dlam.imag / (2 * np.pi)
        zeta = -lam_sel.real / mag
        dmag = np.real(np.conj(lam_sel)[:, None] * dlam) / mag[:, None]
        dzeta = -(dlam.real * mag[:, None] - lam_sel.real[:, None] * dmag) / mag[:, None] ** 2
        self.dominant = self._dominant_bodies(v)
        return freq, zeta, dfreq, dzeta

    def _dominant_bodies(self, v: np.ndarray) -> list[str]:
        """Body with the largest modal kinetic energy, per eigenvector column."""
        amp = np.array([s * v[c] for c, s in self._owner])  # bodies x modes
        kinetic = self._J[:, None] * np.abs(amp) ** 2
        return [self.model.body_names[k] for k in np.argmax(kinetic, axis=0)]


def match(model_freq: np.ndarray, targets: list[Target], dominant: list[str] | None = None) -> np.ndarray:
    """Index of the model mode matched to each target.

    Targets with an ``owner`` take the nearest mode whose dominant body is that
    owner (when ``dominant`` is given). The rest are matched in ascending order
    when the counts agree, else by the assignment minimising the log-frequency
    distance.
    """
    tf = np.array([t.frequency_hz for t in targets])
    if len(tf) > len(model_freq):
        raise InputError(f"{len(tf)} target modes but the model has only {len(model_freq)} elastic modes")
    out = np.full(len(tf), -1)
    if dominant is not None:
        for i, t in enumerate(targets):
            cand = [j for j, d in enumerate(dominant) if d == t.owner and j not in out]
            if t.owner and cand:
                out[i] = min(cand, key=lambda j: abs(np.log(model_freq[j] / t.frequency_hz)))
    free_t = [i for i in range(len(tf)) if out[i] < 0]
    free_m = [j for j in range(len(model_freq)) if j not in out]
    if len(free_t) == len(free_m):
        out[free_t] = free_m
    else:
        cost = np.abs(np.log(tf[free_t][:, None]) - np.log(model_freq[free_m][None, :]))
        rows, cols = linear_sum_assignment(cost)
        out[np.array(free_t)[rows]] = np.array(free_m)[cols]
    return out


@dataclass
class CalibrationResult:
    params: PowertrainParams
    fit: list[str]
    start: dict
    final: dict
    table: list  # per target: target f, model f, deviation, target zeta, model zeta
    success: bool
    message: str
    evaluations: int
    prior_weight: float = 1.0
    bounds: dict | None = None  # {name: (lo, hi)} the fit searched in
    sensitivity: dict | None = None  # {name: (target Hz, d ln f/d ln p, d zeta/d ln p)} of its most sensitive mode
    keep_table: list = ()  # per kept target: target f, model f, deviation, variant


def calibrate(params: PowertrainParams, targets: list[Target], fit=DEFAULT_FIT, variant: str = "no-backlash",
              freq_tol: float = 0.005, damping_tol: float = 0.2, damping_weight: float = 0.3,
              prior_weight: float = 1.0, max_nfev: int = 200, bounds: dict | None = None,
              loss: str = "linear", keep=()) -> CalibrationResult:
    """Fit ``fit`` parameters of ``params`` to ``targets``; see the module docstring.

    Parameters
    ----------
    params : PowertrainParams
        Start values (the prior pulls toward them).
    targets : list of Target
        Target modes.
    fit : sequence of str
        ``"section.field"`` names to fit.
    variant : {"no-backlash", "backlash"}
    freq_tol, damping_tol, damping_weight : float
        Residual scales (module docstring).
    prior_weight : float
        Pull toward the start values per log-unit (0 switches it off).
    max_nfev : int
        Evaluation budget of the least-squares solver.
    bounds : dict, optional
        ``{name: (lo, hi)}`` search bounds (default: the physical bounds of
        :func:`dctctrl.params.bounds`); see :func:`fit_bounds`.
    loss : {"linear", "soft_l1", "cauchy"}
        Loss of :func:`scipy.optimize.least_squares` on the residuals (scale 1,
        i.e. ``freq_tol``): a robust loss lets targets the model cannot reach
        (the backlash column) weigh less than the ones it can.
    keep : sequence of (variant, list of Target, freq_tol)
        Further target sets fitted at the same time, each on its own model
        variant with its own frequency scale: e.g. the no-backlash column kept
        within 0.05% while the backlash column is fitted. Their frequency
        residuals join the least squares; their damping ratios do not.
    """
    if loss not in LOSSES:
        raise InputError(f"loss must be one of {', '.join(LOSSES)}, got {loss!r}")
    fit = list(fit)
    sens = ModalSensitivity(params, fit, variant)
    kept = [(ModalSensitivity(params, fit, v), t, np.array([x.frequency_hz for x in t]), tol) for v, t, tol in keep]
    bnds = dict(params_mod.bounds(params))
    if bounds is not None:
        bnds.update({n: tuple(bounds[n][:2]) for n in fit if n in bounds})
    start = np.array([sens.model.p0[i] for i in sens.fit_idx])
    if np.any(start <= 0):
        bad = [n for n, v in zip(fit, start) if v <= 0]
        raise InputError(f"{params.source}: cannot fit parameters that start at zero: {', '.join(bad)}")
    lo = np.log([max(bnds[n][0], 1e-9 * bnds[n][1]) for n in fit])
    hi = np.log([bnds[n][1] for n in fit])
    z0 = np.clip(np.log(start), lo + 1e-12, hi - 1e-12)
    tf = np.array([t.frequency_hz for t in targets])
    has_z = np.array([t.damping_ratio is not None for t in targets])
    tz = np.array([t.damping_ratio or 0.0 for t in targets])
    zscale = damping_tol * tz + 5e-4
    # damping values are the least known: pull them toward their start far more weakly
    prior = np.array([prior_weight * (0.05 if n.endswith((".c", "_c")) else 1.0) for n in fit])

    def pieces(z):
        values = np.exp(z)
        freq, zeta, dfreq, dzeta = sens.evaluate(values)
        order = match(freq, targets, sens.dominant)
        f, zt, df, dzt = freq[order], zeta[order], dfreq[order], dzeta[order]
        r = [np.log(f / tf) / freq_tol, damping_weight * (zt - tz)[has_z] / zscale[has_z], prior * (z - np.log(start))]
        # chain rule to log-parameters: d/dz = values * d/dp
        J = [df / f[:, None] / freq_tol * values, damping_weight * dzt[has_z] / zscale[has_z, None] * values,
             np.diag(prior)]
        for ks, kt, ktf, tol in kept:
            kf, _, kdf, _ = ks.evaluate(values)
            ko = match(kf, kt, ks.dominant)
            r.append(np.log(kf[ko] / ktf) / tol)
            J.append(kdf[ko] / kf[ko][:, None] / tol * values)
        return np.concatenate(r), np.vstack(J)

    cache = {}

    def fun(z):
        cache["z"], (cache["r"], cache["J"]) = z.copy(), pieces(z)
        return cache["r"]

    def jac(z):
        if "z" not in cache or not np.array_equal(cache["z"], z):
            fun(z)
        return cache["J"]

    sol = least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=max_nfev,
                        xtol=1e-12, ftol=1e-12, gtol=1e-10, loss=loss)
    final_values = np.exp(sol.x)
    new = params_mod.replace(params, dict(zip(fit, map(float, final_values))))
    freq, zeta, dfreq, dzeta = sens.evaluate(final_values)
    o = match(freq, targets, sens.dominant)
    table = [
        dict(target_hz=t.frequency_hz, model_hz=float(freq[j]), deviation=float(freq[j] / t.frequency_hz - 1),
             target_damping=t.damping_ratio, model_damping=float(zeta[j]))
        for t, j in zip(targets, o)
    ]
    # per parameter, the target mode it moves most (log-frequency, or damping ratio for a damping)
    sf = dfreq[o] / freq[o][:, None] * final_values
    sz = dzeta[o] * final_values
    sensitivity = {}
    for k, n in enumerate(fit):
        col = sz[:, k] if _is_damping(n) else sf[:, k]
        i = int(np.argmax(np.abs(col)))
        sensitivity[n] = (targets[i].frequency_hz, float(sf[i, k]), float(sz[i, k]))
    keep_table = []
    for ks, kt, _, _ in kept:
        kf, kz, _, _ = ks.evaluate(final_values)
        ko = match(kf, kt, ks.dominant)
        keep_table += [dict(variant=ks.model.variant, target_hz=t.frequency_hz, model_hz=float(kf[j]),
                            deviation=float(kf[j] / t.frequency_hz - 1), target_damping=t.damping_ratio,
                            model_damping=float(kz[j])) for t, j in zip(kt, ko)]
    return CalibrationResult(new, fit, dict(zip(fit, map(float, start))), dict(zip(fit, map(float, final_values))),
                             table, bool(sol.success), str(sol.message), int(sol.nfev), float(prior_weight),
                             {n: (float(np.exp(a)), float(np.exp(b))) for n, a, b in zip(fit, lo, hi)}, sensitivity,
                             keep_table)


def _is_damping(name: str) -> bool:
    return name.endswith((".c", "_c"))


def choose_prior_weight(params: PowertrainParams, targets: list[Target], fit=DEFAULT_FIT,
                        variant: str = "no-backlash", accuracy: float = 1e-3, grid=PRIOR_GRID,
                        required: int | None = None, keep_accuracy: float = 1e-3, **kwargs):
    """The largest prior weight of ``grid`` at which the target frequencies are within ``accuracy``.

    The criterion keeps the fit as close to its sources as the required accuracy
    allows: a weaker pull is used only when a stronger one misses a target.
    ``required`` targets (default: all) must lie within ``accuracy``, and every
    target of ``keep`` (a keyword of :func:`calibrate`) within ``keep_accuracy``.

    Parameters
    ----------
    params, targets, fit, variant
        As for :func:`calibrate`.
    accuracy : float
        Largest relative frequency deviation accepted (0.001 = 0.1%).
    grid : sequence of float
        Weights to try, strongest first.
    **kwargs
        Passed to :func:`calibrate` (``bounds``, ``max_nfev``, ...).

    Returns
    -------
    result : CalibrationResult
        The fit at the chosen weight, or, when no weight meets the criterion,
        the fit with the most targets within ``accuracy``.
    scan : list of dict
        Per weight tried: ``prior_weight``, ``max_abs_deviation``, ``within`` (targets within
        ``accuracy``), ``keep_max_abs_deviation``, ``accepted``.
    """
    if not grid:
        raise InputError("prior-weight grid is empty")
    need = len(targets) if required is None else required
    scan, best = [], None
    for w in sorted(grid, reverse=True):
        res = calibrate(params, targets, fit, variant, prior_weight=w, **kwargs)
        devs = [abs(r["deviation"]) for r in res.table]
        within = sum(d <= accuracy for d in devs)
        keep_dev = max((abs(r["deviation"]) for r in res.keep_table), default=0.0)
        ok = within >= need and keep_dev <= keep_accuracy
        scan.append(dict(prior_weight=w, max_abs_deviation=max(devs), within=within,
                         keep_max_abs_deviation=keep_dev, accepted=ok))
        if best is None or (within, -max(devs)) > best[0]:
            best = ((within, -max(devs)), res)
        if ok:
            return res, scan
    return best[1], scan


def outside_source_notes(res: CalibrationResult, ranges: dict[str, SourceRange]) -> dict[str, str]:
    """``{name: tag}`` for every fitted value outside its stated source range.

    The tag is ``[fitted, outside source: <start>] <reason>``; the reason names
    the target mode the parameter moves most (from the exact sensitivities).
    """
    notes = {}
    for n, v in res.final.items():
        r = ranges.get(n)
        if r is None or r.contains(v):
            continue
        f, s_f, s_z = (res.sensitivity or {}).get(n, (float("nan"), 0.0, 0.0))
        what = (f"the damping ratio of Table 1's {f:g} Hz mode (d zeta/d ln p = {s_z:.2g})" if _is_damping(n)
                else f"Table 1's {f:g} Hz mode (d ln f/d ln p = {s_f:.2g})")
        notes[n] = (f"{OUTSIDE_TAG} {res.start[n]:.4g}, range {r.lo:.3g}..{r.hi:.3g}] {what} needs "
                    f"{'less' if v < r.lo else 'more'} than its source allows")
    return notes


_VALUE_LINE = re.compile(r"^(?P<key>[A-Za-z_][A-Za-z0-9_]*)(?P<eq>\s*=\s*)(?P<value>[^#\n]*?)(?P<pad>\s*)(?P<comment>#.*)?$")


_PROVENANCE = re.compile(r"^(?P<unit>[^\[]*?)\s*\[(?P<tag>[^\]]+)\]\s*(?P<rest>.*)$")


def rewrite_toml(text: str, values: dict[str, float], note: str, tags: dict[str, str] | None = None) -> str:
    """Replace ``section.key`` values in TOML ``text``, keeping layout and comments.

    A replaced line's comment ``# <unit> [<tag>] <text>`` becomes
    ``# <unit> [calibrated] <note>, start <old value>; [<tag>] <text>``; the
    original provenance is kept when a calibrated file is calibrated again.
    ``tags`` adds a text per name after the start value (the ``outside source``
    tags of :func:`outside_source_notes`).
    """
    tags = tags or {}

    def line_for(name, m):
        old = m.group("value").strip()
        comment = (m.group("comment") or "#").lstrip("#").strip()
        prov = _PROVENANCE.match(comment)
        unit, origin = (prov.group("unit"), f"[{prov.group('tag')}] {prov.group('rest')}".strip()) if prov \
            else ("", comment)
        if prov and prov.group("tag") == "calibrated":
            origin = prov.group("rest").partition(";")[2].strip()
        new_value = f"{values[name]:.6g}"
        if "." not in new_value and "e" not in new_value:
            new_value += ".0"
        line = f"{m.group('key')}{m.group('eq')}{new_value}"
        extra = f" {tags[name]}" if name in tags else ""
        return f"{line:<40}# {unit} [calibrated] {note}, start {old}{extra}; {origin}".rstrip()

    return replace_values(text, values, line_for)
