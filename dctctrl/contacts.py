"""Contact damping of the backlash model from a damping ratio (the damped-contact model).

The calibration to the paper's backlash column leaves the gear-mesh and
dog-spline contacts almost undamped (Table 1 gives their modes damping ratios
near zero). The paper itself names the missing mesh damping as a limitation.
The damped-contact model gives each contact the damping of a literature damping
ratio on the contact's *own* mass-spring:

* gear mesh ``N``: ``c = 2 zeta sqrt(k m_eq)`` [N s/m] with the mesh stiffness
  ``k = gearN.mesh_k`` and the equivalent mass of the two gears along the line
  of action, ``m_eq = 1 / (r_g^2/J_g + r_p^2/J_p)``, ``r_p = ratio r_g``;
* dog spline of synchronizer ``N``: ``c = 2 zeta sqrt(k J_eq)`` [N m s/rad]
  with ``k = syncN.spline_k`` and ``J_eq = J_p J_h/(J_p + J_h)`` of the gear
  ``gearN.J_pinion`` and the hub ``syncN.J_hub`` the teeth connect.

``python -m dctctrl.contacts [SRC] [DEST] [--zeta Z]`` writes ``DEST`` (default
``models/reference_damped_contacts.toml``) as a copy of ``SRC`` (default
``models/reference.toml``) with these four values and their provenance.
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from pathlib import Path

from dctctrl import calibrate
from dctctrl import params as params_mod
from dctctrl.errors import InputError

#: Damping ratio of the damped-contact model, and the literature range it is taken from.
ZETA = 0.07
ZETA_RANGE = (0.05, 0.10)
#: The damped-contact model shipped in ``models/``.
DAMPED_CONTACTS_MODEL = params_mod.MODELS_DIR / "reference_damped_contacts.toml"


def contact_damping(p: params_mod.PowertrainParams, zeta: float = ZETA) -> dict[str, tuple[float, str]]:
    """``{"section.field": (value, note)}`` of the four contact dampings at damping ratio ``zeta``.

    Parameters
    ----------
    p : PowertrainParams
        The model whose contact stiffnesses and inertias set the dampings.
    zeta : float
        Damping ratio of each contact's own mass-spring, in (0, 1).

    Raises
    ------
    InputError
        ``zeta`` outside (0, 1).
    """
    if not (math.isfinite(zeta) and 0 < zeta < 1):
        raise InputError(f"contact damping ratio zeta = {zeta!r} must lie in (0, 1)")
    out = {}
    for n in (1, 2):
        g = getattr(p, f"gear{n}")
        r_p = g.ratio * g.r_gear
        m_eq = 1.0 / (g.r_gear ** 2 / g.J_gear + r_p ** 2 / g.J_pinion)
        c = 2 * zeta * math.sqrt(g.mesh_k * m_eq)
        out[f"gear{n}.mesh_c"] = (c, f"N s/m [lit] c = 2 zeta sqrt(k m_eq), zeta = {zeta:g} (gear-mesh damping ratio "
                                     f"{ZETA_RANGE[0]:g}..{ZETA_RANGE[1]:g} of the gear-dynamics literature), "
                                     f"k = mesh_k = {g.mesh_k:.4g} N/m, m_eq = 1/(r_g^2/J_gear + r_p^2/J_pinion) = "
                                     f"{m_eq:.4g} kg")
        s = getattr(p, f"sync{n}")
        J_eq = g.J_pinion * s.J_hub / (g.J_pinion + s.J_hub)
        c = 2 * zeta * math.sqrt(s.spline_k * J_eq)
        out[f"sync{n}.spline_c"] = (c, f"N m s/rad [lit] c = 2 zeta sqrt(k J_eq), zeta = {zeta:g} (as the meshes), "
                                       f"k = spline_k = {s.spline_k:.4g} N m/rad, J_eq = J_pinion J_hub/(J_pinion + "
                                       f"J_hub) = {J_eq:.4g} kg m^2 of gear{n}.J_pinion and sync{n}.J_hub")
    return out


def damped_text(text: str, values: dict[str, tuple[float, str]], source_name: str) -> str:
    """TOML ``text`` with ``values`` replaced, each comment the value's note and the value it replaced."""
    def line_for(name, m):
        v, note = values[name]
        code = f"{m.group('key')}{m.group('eq')}{v:.6g}"
        return f"{code:<40}# {note}; {source_name}: {m.group('value').strip()}"

    header = (f"# Damped-contact model: {source_name} with the gear-mesh and dog-spline dampings of a damping\n"
              f"# ratio on each contact's own mass-spring (dctctrl.contacts). Written by\n"
              f"# `python -m dctctrl.contacts`; edit {source_name} and rerun it, not this file.\n")
    return header + calibrate.replace_values(text, values, line_for)


def damped_contacts(path: str | Path = DAMPED_CONTACTS_MODEL) -> dict[str, float]:
    """The four contact dampings of a damped-contact model file (``section.field`` -> value)."""
    p = params_mod.load(path)
    return {f"gear{n}.mesh_c": getattr(p, f"gear{n}").mesh_c for n in (1, 2)} | \
        {f"sync{n}.spline_c": getattr(p, f"sync{n}").spline_c for n in (1, 2)}


def main(argv=None) -> int:
    """``python -m dctctrl.contacts [SRC] [DEST] [--zeta Z]``; bad input is exit code 2 and one line."""
    ap = argparse.ArgumentParser(prog="python -m dctctrl.contacts", description=__doc__.splitlines()[0])
    ap.add_argument("src", nargs="?", default=str(params_mod.REFERENCE_MODEL))
    ap.add_argument("dest", nargs="?", default=str(DAMPED_CONTACTS_MODEL))
    ap.add_argument("--zeta", default=str(ZETA))
    args = ap.parse_args(argv)
    try:
        try:
            zeta = float(args.zeta)
        except ValueError:
            raise InputError(f"--zeta {args.zeta!r} is not a number") from None
        src = Path(args.src)
        p = params_mod.load(src)
        text = damped_text(src.read_text(encoding="utf-8"), contact_damping(p, zeta), src.name)
        dest = Path(args.dest)
        params_mod.from_dict(tomllib.loads(text), source=str(dest))  # never write an invalid file
        tmp = dest.with_suffix(dest.suffix + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(dest)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
