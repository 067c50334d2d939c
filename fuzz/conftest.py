"""Loaded by pytest (and so by HypoFuzz) only when it collects ``fuzz/``, before
:mod:`fuzz.hypofuzz_targets` is imported (``@given`` takes its settings when a test is
defined): registers and loads the ``trail-fuzz`` settings profile, whose database every fuzzing
machine shares.

``TRAIL_FUZZ_DATABASE``: a folder (default ``.hypothesis/examples``, the suite's own), e.g. on a
network file system mounted on every machine; or ``TRAIL_FUZZ_REDIS``: a ``redis://host:port/db``
URL (``pip install "hypothesis[redis]"``).
"""

import os

from hypothesis import HealthCheck, settings


def _database():
    url = os.environ.get("TRAIL_FUZZ_REDIS")
    if url:
        import redis  # hypothesis[redis]
        from hypothesis.extra.redis import RedisExampleDatabase

        return RedisExampleDatabase(redis.Redis.from_url(url))
    from hypothesis.database import DirectoryBasedExampleDatabase

    return DirectoryBasedExampleDatabase(os.environ.get("TRAIL_FUZZ_DATABASE", ".hypothesis/examples"))


# no deadline: a first call compiles traversals for seconds
settings.register_profile("trail-fuzz", database=_database(), deadline=None,
                          suppress_health_check=list(HealthCheck), max_examples=200)
settings.load_profile("trail-fuzz")

collect_ignore = ["campaign.py", "cli.py", "minimize.py", "mutate.py", "repro.py", "replay_cli.py"]
