"""Hypothesis profiles for the property suite.

- ``ci``: Hypothesis's own ``ci`` profile (loaded by Hypothesis itself when ``CI=true``:
  derandomized, no example database, no deadline) with more examples per property;
- ``dev`` (the default here): random, with the local example database, fewer examples;
- ``fuzz``: long runs, many examples, database on (``trail fuzz`` and ``trail check --profile fuzz``).

No profile has a deadline: JAX compiles make the first examples slow, and no property may
depend on wall-clock time. Select with ``HYPOTHESIS_PROFILE=name`` (or ``CI=true`` for ci).
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

SLOW_OK = (HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much,
           HealthCheck.large_base_example)

EXAMPLES = {"ci": 80, "dev": 60, "fuzz": 5000}


def register() -> str:
    """Register the profiles and load the selected one; returns its name."""
    settings.register_profile("ci", parent=settings.get_profile("ci"), max_examples=EXAMPLES["ci"],
                              suppress_health_check=SLOW_OK, deadline=None)
    settings.register_profile("dev", max_examples=EXAMPLES["dev"], suppress_health_check=SLOW_OK,
                              deadline=None)
    settings.register_profile("fuzz", max_examples=EXAMPLES["fuzz"], suppress_health_check=SLOW_OK,
                              deadline=None)
    name = os.environ.get("HYPOTHESIS_PROFILE") or ("ci" if os.environ.get("CI") else "dev")
    settings.load_profile(name)
    return name
