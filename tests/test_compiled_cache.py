"""The compiled-code cache: private to the user, and a library is loaded only if it is the one built."""

import json
import os
import stat

import casadi as ca
import numpy as np
import pytest

from dctctrl import integrators

pytestmark = pytest.mark.skipif(integrators.compiler() is None, reason="no C compiler")


def _fn():
    x = ca.SX.sym("x", 2)
    return ca.Function("cache_probe", [x], [3 * x[0] - x[1]])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("DCTCTRL_CACHE", str(d))
    return d


@pytest.fixture
def builds(monkeypatch):
    """The number of compilations so far (a list, appended to on every build)."""
    calls = []
    real = integrators._build

    def counting(*args, **kw):
        calls.append(args)
        return real(*args, **kw)

    monkeypatch.setattr(integrators, "_build", counting)
    return calls


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_cache_is_created_private(cache, builds):
    lib = integrators.compiled_library([_fn()])
    assert lib.parent == cache and _mode(cache) == 0o700
    record = json.loads((cache / (lib.name + ".json")).read_text())
    assert set(record) == {"function", "source_sha256", "library_sha256"}
    assert integrators.compiled_library([_fn()]) == lib and len(builds) == 1  # verified, reused


def test_a_looser_existing_cache_is_made_private(cache):
    cache.mkdir()
    os.chmod(cache, 0o777)
    integrators.compiled_library([_fn()])
    assert _mode(cache) == 0o700


def test_a_tampered_library_is_rebuilt_not_loaded(cache, builds):
    lib = integrators.compiled_library([_fn()])
    good = lib.read_bytes()
    lib.write_bytes(b"\x7fELF not the library that was built")
    assert integrators.compiled_library([_fn()]) == lib
    assert len(builds) == 2 and lib.read_bytes() != b"\x7fELF not the library that was built"
    assert len(lib.read_bytes()) == len(good)
    (g,) = integrators.compiled(_fn())
    assert float(g(np.array([1.5, 0.25]))) == 4.25


def test_a_library_whose_record_names_another_source_is_rebuilt(cache, builds):
    lib = integrators.compiled_library([_fn()])
    rec_path = cache / (lib.name + ".json")
    rec = json.loads(rec_path.read_text())
    rec_path.write_text(json.dumps({**rec, "source_sha256": "0" * 64}))
    integrators.compiled_library([_fn()])
    assert len(builds) == 2 and json.loads(rec_path.read_text())["source_sha256"] == rec["source_sha256"]


def test_a_library_without_its_record_is_rebuilt(cache, builds):
    lib = integrators.compiled_library([_fn()])
    (cache / (lib.name + ".json")).unlink()
    integrators.compiled_library([_fn()])
    assert len(builds) == 2 and (cache / (lib.name + ".json")).is_file()


def test_a_cache_that_is_a_symlink_is_not_used(tmp_path, monkeypatch):
    real = tmp_path / "elsewhere"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    monkeypatch.setenv("DCTCTRL_CACHE", str(tmp_path / "link"))
    with pytest.raises(integrators.SolverError, match="not a folder"):
        integrators.compiled_library([_fn()])
    with pytest.warns(RuntimeWarning, match="not a folder"):
        (g,) = integrators.compiled(_fn())  # falls back to CasADi's virtual machine
    assert float(g(np.array([1.0, 1.0]))) == 2.0
    assert list(real.iterdir()) == []
