import pytest

from dctctrl import params, profiles
from dctctrl.simulate import Options, Simulator

#: Files of long tests that share no module fixture: with ``-n N`` their tests spread over the workers.
SPREAD_FILES = {"test_bench.py", "test_cli.py", "test_engagement_experiments.py", "test_ensemble_search.py",
                "test_examples.py", "test_safety.py", "test_spread.py"}


def pytest_collection_modifyitems(items):
    """With pytest-xdist (``--dist loadgroup``): each test file on one worker, so that its module fixtures are
    built once, but each test of :data:`SPREAD_FILES` on its own, so that no worker waits on another's long file."""
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group(item.nodeid if name in SPREAD_FILES else name))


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
