import pytest

from dctctrl import params, profiles
from dctctrl.simulate import Options, Simulator


@pytest.fixture(scope="session")
def ref():
    """The built-in reference parameter set."""
    return params.reference()


@pytest.fixture(scope="session")
def simulator():
    """Shared simulators of the reference model: ``simulator(variant, options)``, built once per session.

    A simulator runs any profile with its number of segments exactly as a fresh one
    would (``test_one_simulator_runs_other_profiles_bit_for_bit``), so tests that only
    need results of constant-pressure engagements share one build per variant and
    options and pass the profile to ``run``: ``simulator("backlash").run(+1,
    profile=profiles.constant(10e6))``.
    """
    p = params.reference()
    built = {}

    def get(variant: str = "no-backlash", options: Options = Options()) -> Simulator:
        key = (variant, options)
        if key not in built:
            built[key] = Simulator(p, profiles.constant(2e6), variant, options)
        return built[key]

    return get
