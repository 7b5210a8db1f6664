import pytest

from dctctrl import params


@pytest.fixture(scope="session")
def ref():
    """The built-in reference parameter set."""
    return params.reference()
