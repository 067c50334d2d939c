import gc

import pytest

from properties.compiles import map_count
from properties.profiles import register

PROFILE = register()

# Every compiled XLA CPU program keeps a few hundred code and data sections mapped while JAX's
# caches hold it; the whole suite compiles enough programs (planted faults, 40-mesh compile
# counts, every width and bucket) to reach the kernel's vm.max_map_count (65,530 by default),
# where LLVM crashes while compiling the next one. jax.clear_caches() releases them.
MAP_BUDGET = 30_000


def pytest_collection_modifyitems(config, items):
    """Under CI=true the tests marked ``long`` are skipped (the suite's budget is 15 minutes on
    2 cores); TRAIL_LONG=1 runs them too: ``TRAIL_LONG=1 python -m pytest -q -n auto -m long``."""
    import os

    if not os.environ.get("CI") or os.environ.get("TRAIL_LONG") == "1":
        return
    skip = pytest.mark.skip(reason="long: TRAIL_LONG=1 runs it (CI runs the cheaper twin)")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)


def pytest_report_header(config):
    return f"hypothesis profile: {PROFILE}"


@pytest.fixture(autouse=True)
def _release_compiled_programs():
    yield
    if map_count() > MAP_BUDGET:
        import jax

        jax.clear_caches()
        gc.collect()
