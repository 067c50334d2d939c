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
    """The tests marked ``long`` are skipped unless TRAIL_LONG=1, whoever runs the suite (CI or
    a user, with or without ``CI=true``): the plain README command runs what CI runs, within
    15 minutes on 2 cores. ``TRAIL_LONG=1 python -m pytest -q -n auto -m long`` runs them
    (what each repeats is said by its marker). Naming a long test by its node id runs it too."""
    import os

    if os.environ.get("TRAIL_LONG") == "1":
        return
    named = {a.split("[")[0] for a in config.args if "::" in a}
    skip = pytest.mark.skip(reason="long: TRAIL_LONG=1 runs it (the suite runs the cheaper twin)")
    for item in items:
        if "long" in item.keywords and item.nodeid.split("[")[0] not in named:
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
