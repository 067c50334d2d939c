"""The suite has teeth: every deliberately wrong traversal in tests/mutants.py is caught by at
least one theorem, on the regression corpus's cases of that theorem (``fuzz/corpus``, run first
as ``trail check`` runs them) or within a bounded number of generated examples.

The single-sentinel flaw shows in few random trees: a derandomized search met it
after 57, 654 or more than 200 examples of ``no_leaf_twice_and_visit_sets`` depending on the
Hypothesis version and the code around it, so its minimized case is kept in the corpus, which
is what makes the catch independent of the sequence."""

from __future__ import annotations

import json
import os

import pytest
from hypothesis import Phase, given, settings

from mutants import MUTANTS, PROVED_IN_CI
from properties import strategies as S
from properties import theorems as T
from properties import harness, runner

BUDGET = 200  # examples per theorem before a mutant counts as surviving
ORDER = ("closest_hit_bit_identical", "no_leaf_twice_and_visit_sets", "terminates_within_bound",
         "enough_stack_means_no_restart", "fixed_interval_same_visits")


# the theorem tried first for each mutant (the one that caught it when this test was written);
# the others are tried after it, so a mutant counts as surviving only if every theorem misses it
FIRST = {"no_last_child_bit": "no_leaf_twice_and_visit_sets",
         "sentinel_read_as_last_child": "no_leaf_twice_and_visit_sets"}


def hunt(mutant: str):
    """(theorem, examples until the first failure) for the first theorem that catches it: its
    corpus cases first, then generated ones (examples counts both)."""
    first = FIRST.get(mutant, ORDER[0])
    for name in (first,) + tuple(n for n in ORDER if n != first):
        corpus = runner.corpus_cases(name)
        for i, case in enumerate(corpus):
            with harness.compiled_as(mutant), MUTANTS[mutant]():
                try:
                    T.THEOREMS[name](case)
                    continue
                except AssertionError:
                    pass
            T.THEOREMS[name](case)  # control: the real traversal passes the case that caught it
            return name, i + 1
        seen = [0]
        check = _checker(name, seen, BUDGET)
        caught = False
        with harness.compiled_as(mutant), MUTANTS[mutant]():
            try:
                check()
            except AssertionError:
                caught = True
        if caught:
            # control: the real traversal passes the very examples that caught the mutant
            _checker(name, [0], seen[0])()
            return name, len(corpus) + seen[0]
    return None, None


def _checker(name, seen, budget):
    @settings(max_examples=budget, phases=[Phase.generate], derandomize=True, database=None,
              report_multiple_bugs=False, deadline=None)
    @given(S.cases(max_nodes=12, max_depth=12))  # small trees: one size class, few compiles
    def check(case):
        seen[0] += 1
        T.THEOREMS[name](case)

    return check


# in CI the faults of mutants.PROVED_IN_CI are caught by the prover instead (tests/test_exhaustive.py)
@pytest.mark.parametrize("mutant", [pytest.param(m, marks=pytest.mark.long) if m in PROVED_IN_CI
                                    else m for m in sorted(MUTANTS)])
def test_mutant_is_caught(mutant):
    theorem, examples = hunt(mutant)
    report = os.environ.get("TRAIL_MUTANT_REPORT")
    if report:
        with open(report, "a") as f:
            f.write(json.dumps({"mutant": mutant, "theorem": theorem, "examples": examples}) + "\n")
    assert theorem is not None, (f"mutant {mutant} survived the corpus and {BUDGET} generated "
                                 "examples of every theorem")
