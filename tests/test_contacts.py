"""The damped-contact model: contact damping from a damping ratio, the shipped file, its use by compare."""

import math

import pytest

from dctctrl import compare, contacts, linear, params, studies

DAMPED = params.MODELS_DIR / "reference_damped_contacts.toml"


def test_shipped_file_is_the_reference_with_the_four_contact_dampings(tmp_path):
    """``python -m dctctrl.contacts`` on the committed reference writes the committed damped-contact file."""
    dest = tmp_path / "d.toml"
    assert contacts.main([str(params.REFERENCE_MODEL), str(dest)]) == 0
    assert dest.read_text() == DAMPED.read_text()
    ref, damped = params.flat(params.reference()), params.flat(params.load(DAMPED))
    changed = {n for n in ref if ref[n] != damped[n]}
    assert changed == {"gear1.mesh_c", "gear2.mesh_c", "sync1.spline_c", "sync2.spline_c"}


def test_contact_damping_is_the_damping_ratio_on_the_contacts_own_mass_spring():
    """Independent route: the undamped two-inertia contact has k/m_eq = omega^2, so c = 2 zeta m_eq omega."""
    ref = params.reference()
    for n in (1, 2):
        g, s = getattr(ref, f"gear{n}"), getattr(ref, f"sync{n}")
        # mesh: the gears as translating masses J/r^2 at their base radii, in series
        m_g, m_p = g.J_gear / g.r_gear ** 2, g.J_pinion / (g.ratio * g.r_gear) ** 2
        m_eq = m_g * m_p / (m_g + m_p)
        omega = math.sqrt(g.mesh_k / m_eq)
        assert contacts.contact_damping(ref, 0.05)[f"gear{n}.mesh_c"][0] == pytest.approx(2 * 0.05 * m_eq * omega,
                                                                                          rel=1e-12)
        J_eq = 1 / (1 / g.J_pinion + 1 / s.J_hub)
        omega = math.sqrt(s.spline_k / J_eq)
        assert contacts.contact_damping(ref, 0.1)[f"sync{n}.spline_c"][0] == pytest.approx(2 * 0.1 * J_eq * omega,
                                                                                           rel=1e-12)
    assert contacts.ZETA_RANGE[0] <= contacts.ZETA <= contacts.ZETA_RANGE[1]


def test_damped_mesh_modes_carry_about_the_contact_damping_ratio():
    """Linearised with every lash in contact, the mesh-dominated modes of the damped file are damped at
    about ZETA (the mesh's own mass-spring is not isolated, so within a factor 2), the reference's far less."""
    _, _, damped = linear.analyse(params.load(DAMPED), "backlash")
    _, _, ref = linear.analyse(params.reference(), "backlash")
    for ma, lo, hi in ((damped, 0.5 * contacts.ZETA, 2 * contacts.ZETA), (ref, 0.0, 0.01)):
        mesh = [m.damping_ratio for m in ma.modes if m.dominant in ("gear1_mesh", "gear2_mesh")]
        assert mesh and all(lo <= z <= hi for z in mesh), mesh


def test_compare_damped_evaluation_uses_the_files_values():
    values = contacts.damped_contacts(DAMPED)
    assert studies.DAMPED_CONTACTS == values
    assert dict(compare.MODEL_VARIANTS["backlash-damped"][1]) == values


@pytest.mark.parametrize("argv", [["--zeta", "abc"], ["--zeta", "1.5"], ["missing.toml", "x.toml"]])
def test_bad_input_is_exit_2_and_one_line(tmp_path, capsys, argv):
    argv = [a if a != "x.toml" else str(tmp_path / a) for a in argv]
    if argv[0].startswith("--"):
        argv = [str(params.REFERENCE_MODEL), str(tmp_path / "out.toml")] + argv
    assert contacts.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")
    assert not any(tmp_path.iterdir())
