import os

import pytest
from hypothesis import HealthCheck, Phase, settings

settings.register_profile(
    "ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile(
    "dev", max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
# tools/mutation.py: a failing example only has to be found, not shrunk, and nothing is
# written to a database inside the temporary copy
settings.register_profile(
    "mutation",
    max_examples=20,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
    database=None,
)
settings.load_profile(
    "mutation" if os.environ.get("ZIH_MUTATION") else "ci" if os.environ.get("CI") else "dev"
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLES = os.path.join(ROOT, "examples")


@pytest.fixture
def star5():
    from zihdesign.graph import family

    return family("star", 5)


@pytest.fixture
def examples_dir():
    return EXAMPLES
