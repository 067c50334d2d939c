"""Fuzz campaigns, repro cases and minimization for the restart-trail harness.

- :mod:`fuzz.repro`: the versioned JSON repro-case format (exact floats), ``save``/``load``/``replay``.
- :mod:`fuzz.minimize`: a structural minimizer for failing cases Hypothesis did not generate.
- :mod:`fuzz.mutate`: a Hypothesis strategy of cases mutated from BVHs of the embedded meshes.
- :mod:`fuzz.campaign`: long multi-process campaigns over every theorem, writing repro files.
- :mod:`fuzz.cli`: ``trail fuzz`` (``python -m fuzz.cli``).
- :mod:`fuzz.hypofuzz_targets`: the same properties as ``@given`` tests for HypoFuzz.

``fuzz/corpus/`` holds regression repro cases that must pass forever (``tests/test_fuzz.py``).
"""
