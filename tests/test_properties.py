"""The theorems, checked by Hypothesis over random widths, trees, stack sizes,
geometry and rays (see properties.theorems for each statement and its preconditions)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings

from properties import strategies as S
from properties import theorems as T


@pytest.mark.parametrize("name", sorted(T.THEOREMS))
def test_theorem(name):
    theorem = T.THEOREMS[name]

    @given(S.cases())
    def check(case):
        theorem(case)

    check()


def test_strategy_arguments_are_validated():
    with pytest.raises(ValueError, match="min_width=1 is below"):
        S.widths(min_width=1)
    with pytest.raises(ValueError, match="min_size=5 is larger than max_size=2"):
        S.stack_sizes(min_size=5, max_size=2)
    with pytest.raises(ValueError, match="max_size=33 is above"):
        S.stack_sizes(max_size=33)


def test_theorem_agrees_with_embree():
    @given(S.mesh_cases())
    def check(case):
        T.agrees_with_embree(case)

    check()


def test_theorem_hard_cases_bit_identical():
    from properties import hard_case_strategies as H

    @given(H.hard_traversal_cases())
    @settings(max_examples=40)
    def check(case):
        T.hard_cases_bit_identical(case)
        T.hard_cases_all_hits_parity(case)  # the same cases and compiled programs (issue 23)

    check()


def test_hard_case_theorem_fails_for_the_non_watertight_test():
    """The theorems can fail: Moller-Trumbore lets rays from inside the torus slip through
    shared edges and vertices (about 3.5% of vertex and edge rays in scripts/stability.py), and
    counts others twice (the all-hits parity, issue 23)."""
    from properties import hard_case_strategies as H
    from properties import hard_cases as hc

    mesh = H._hard_mesh("torus", "identity")
    rays = hc.inside_rays(mesh.vertices, mesh.faces, 600, seed=1, origins=mesh.origins)
    bvh, padded = H._hard_bvh(mesh, 4)
    case = H.HardTraversalCase("torus/identity", 4, 1, "none", rays, mesh, bvh, padded)
    T.hard_cases_bit_identical(case)  # watertight: passes
    with pytest.raises(AssertionError, match="from inside torus/identity missed"):
        T.hard_cases_bit_identical(case, intersector="moller-trumbore")
    assert T.hard_cases_all_hits_parity(case)["judged"] == 600  # watertight: passes
    with pytest.raises(AssertionError, match="the parity is wrong"):
        T.hard_cases_all_hits_parity(case, intersector="moller-trumbore")


def test_classify_ill_conditioned_t_near_the_origin():
    """Found by test_theorem_agrees_with_embree: a ray from 1.8e-4 before a torus triangle.
    The exact t is 1.83467824e-4; trail said +83 float32 ulps, Embree -141: both within what
    rounding v - o allows, and a t 1e-7 off is still a mismatch."""
    from trail import scene

    v, f = scene.load("torus")
    v32 = v.astype(np.float32)
    o = np.array([1.0480607748031616, 1.0205737352371216, -0.1868247240781784], np.float32)
    d = np.array([0.07418246567249298, 0.9830993413925171, 0.16736969351768494], np.float32)
    tri_of = lambda p: v32[f[p]]  # noqa: E731
    assert T.classify(o, d, tri_of, 0.00018346903, 3359, 0.00018346577, 3359) == "agree"
    assert T.classify(o, d, tri_of, 0.00018356903, 3359, 0.00018346577, 3359) == "mismatch"
    assert T.t_error_bound(o, d, tri_of(3359), 0.00018346782) < 1e-7


def test_classify_disagreements():
    tri = {0: np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1]], np.float32),
           1: np.array([[0, 0, 2], [1, 0, 2], [0, 1, 2]], np.float32),
           2: np.array([[0, 0, 1], [0, 1, 1], [1, 0, 1]], np.float32)}  # prim 0 again, other winding
    o, d = np.array([0.2, 0.2, 0.0]), np.array([0.0, 0.0, 1.0])
    assert T.classify(o, d, tri.__getitem__, 1.0, 0, 1.0, 0) == "agree"
    assert T.classify(o, d, tri.__getitem__, 1.0, 0, 2.0, 1) == "mismatch"
    assert T.classify(o, d, tri.__getitem__, 1.0, 0, 1.0, 2) == "tie"
    assert T.classify(o, d, tri.__getitem__, 1.0, 0, 1.0, 1) == "mismatch"  # t must be prim 1's
    edge = np.array([0.5, 0.0, 0.0])  # on the edge v0-v1 of both
    assert T.classify(edge, d, tri.__getitem__, 1.0, 0, 2.0, 1) == "graze"
    assert T.classify(o, d, tri.__getitem__, 1.0, 0, np.inf, -1) == "mismatch"
