"""The theorems as ``@given`` tests, for HypoFuzz (and for the campaign, which runs these very
functions, so that all three share database keys).

Run them under HypoFuzz (``pip install -e ".[fuzz]"``, see ``fuzz/README.md``)::

    hypothesis fuzz -n 8 -- fuzz/hypofuzz_targets.py

or once, as ordinary tests, replaying what the database holds::

    python -m pytest fuzz/hypofuzz_targets.py -p no:cacheprovider

The database is chosen by the environment, so that every machine of a distributed run points
at the same one: ``TRAIL_FUZZ_DATABASE`` (a folder, e.g. on a network file system shared by
all fuzzing machines; default ``.hypothesis/examples``) or ``TRAIL_FUZZ_REDIS`` (a
``redis://host:port/db`` URL; needs ``pip install "hypothesis[redis]"``). The settings profile
``trail-fuzz`` is registered and loaded by ``fuzz/conftest.py``, which pytest (and so HypoFuzz)
imports before this module whenever it collects this folder: ``@given`` takes its settings when a
test is defined, so the profile must be loaded first. Importing this module (as the campaign
does) changes no global setting, and the ordinary suite under ``tests/`` never sees the profile.

Each theorem has two targets: ``test_<theorem>`` on generated cases
(:func:`properties.strategies.cases`) and ``test_<theorem>_meshes`` on cases mutated from the
embedded meshes (:func:`fuzz.mutate.mesh_cases`). ``tests/test_fuzz.py`` checks that every
theorem in ``THEOREMS`` has both.
"""

from __future__ import annotations

from hypothesis import given

from fuzz.campaign import check
from fuzz.mutate import mesh_cases
from properties.strategies import cases

GENERATED = cases()
MESHES = mesh_cases()


@given(case=GENERATED)
def test_closest_hit_bit_identical(case):
    check("closest_hit_bit_identical", case)


@given(case=MESHES)
def test_closest_hit_bit_identical_meshes(case):
    check("closest_hit_bit_identical", case)


@given(case=GENERATED)
def test_no_leaf_twice_and_visit_sets(case):
    check("no_leaf_twice_and_visit_sets", case)


@given(case=MESHES)
def test_no_leaf_twice_and_visit_sets_meshes(case):
    check("no_leaf_twice_and_visit_sets", case)


@given(case=GENERATED)
def test_fixed_interval_same_visits(case):
    check("fixed_interval_same_visits", case)


@given(case=MESHES)
def test_fixed_interval_same_visits_meshes(case):
    check("fixed_interval_same_visits", case)


@given(case=GENERATED)
def test_enough_stack_means_no_restart(case):
    check("enough_stack_means_no_restart", case)


@given(case=MESHES)
def test_enough_stack_means_no_restart_meshes(case):
    check("enough_stack_means_no_restart", case)


@given(case=GENERATED)
def test_terminates_within_bound(case):
    check("terminates_within_bound", case)


@given(case=MESHES)
def test_terminates_within_bound_meshes(case):
    check("terminates_within_bound", case)
