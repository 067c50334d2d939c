"""Loaded by pytest (and so by HypoFuzz) only when it collects ``fuzz/``: selects the shared
fuzzing database for :mod:`fuzz.hypofuzz_targets` (see its docstring)."""

from fuzz.hypofuzz_targets import load_profile

load_profile()

collect_ignore = ["campaign.py", "cli.py", "minimize.py", "mutate.py", "repro.py"]
