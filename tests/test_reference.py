"""properties.reference: the float64 transcription of the paper passes every theorem stated for
any implementation, its own tests handle the rays and boxes trail's do, and a fault planted in
it is found by the suite, minimized to a small tree and replayed from its repro file."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings

from properties import protocol, reference
from properties import strategies as S
from properties import theorems as T
from properties.reference import traversal as REF

SMALL = S.cases(max_nodes=12, max_depth=12)  # one size class: few compiles of the brute force


@pytest.mark.parametrize("name", sorted(T.THEOREMS))
def test_reference_holds_theorem(name):
    theorem = T.THEOREMS[name]

    @seed(11)
    @settings(max_examples=25, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(SMALL)
    def check(case):
        theorem(case, impl=REF)

    check()


def test_reference_agrees_with_embree_on_meshes():
    @seed(3)
    @settings(max_examples=4, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(S.mesh_cases(meshes=("bunny", "torus"), max_rays=8))
    def check(case):
        kinds = T.agrees_with_embree(case, impl=REF)
        assert "mismatch" not in kinds

    check()


def test_reference_is_watertight_and_consistent_on_hard_cases():
    from properties import hard_case_strategies as H

    @seed(5)
    @settings(max_examples=3, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(H.hard_traversal_cases(meshes=("torus",), max_rays=12, widths=(4, 6)))
    def check(case):
        T.hard_cases_bit_identical(case, impl=REF)

    check()


def _ray(o, d, tmin=0.0, tmax=math.inf):
    return reference.Ray(o, d, tmin, tmax)


def test_slab_reads_an_origin_on_a_plane_of_a_zero_component_as_inside():
    ray = _ray((1.0, 0.5, -1.0), (0.0, 0.0, 1.0))
    near, far = reference.slab(ray, (1.0, 0.0, 0.0), (2.0, 1.0, 1.0))  # origin on the x = 1 plane
    assert near == 1.0 and far >= 2.0
    near, far = reference.slab(ray, (1.5, 0.0, 0.0), (2.0, 1.0, 1.0))  # beside the box
    assert not near <= far


def test_slab_never_hits_an_empty_slot():
    inf = math.inf
    for d in ((1.0, 0.0, 0.0), (-1.0, -0.0, 0.0), (0.0, 0.0, -1.0), (0.3, -0.2, 0.5)):
        near, far = reference.slab(_ray((0.0, 0.0, 0.0), d), (inf, inf, inf), (-inf, -inf, -inf))
        assert not near <= far, d


def test_triangle_hit_is_clamped_into_its_own_box_and_reads_minus_zero_as_zero():
    tri = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    t, u, v = reference.triangle(_ray((0.25, 0.25, -2.0), (0.0, 0.0, 1.0)), tri)
    assert t == 2.0 and (u, v) == (0.25, 0.25)
    t, _, _ = reference.triangle(_ray((0.25, 0.25, 0.0), (0.0, 0.0, -1.0)), tri)  # starts on it
    assert t == 0.0 and math.copysign(1.0, t) == 1.0
    assert reference.triangle(_ray((0.25, 0.25, 1.0), (0.0, 0.0, 1.0)), tri) is None  # behind
    assert reference.triangle(_ray((0.25, 0.25, -2.0), (0.0, 0.0, 1.0), tmax=1.5), tri) is None


def test_invalid_rays_miss_without_a_step():
    from trail.topology import from_topology

    tris = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]]], np.float32)
    bvh = protocol.Arrays.from_bvh(from_topology([(0,), None], tris, width=2))
    nan, inf = np.float32(np.nan), np.float32(np.inf)
    o = np.array([[0.2, 0.2, 0], [nan, 0, 0], [0.2, 0.2, 0], [0.2, 0.2, 0], [0.2, 0.2, 0]], np.float32)
    d = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 0], [0, inf, 1], [0, 0, 1]], np.float32)
    rays = protocol.Rays(o, d, np.array([0, 0, 0, 0, 2], np.float32), np.array([inf, inf, inf, inf, 1], np.float32))
    for k in (None, 0, 3):
        a = REF.trace(bvh, rays, k=k, cull="none", query="closest")
        assert a.prim.tolist() == [0, -1, -1, -1, -1] and a.t[0] == 1.0
        assert a.steps.tolist()[1:] == [0, 0, 0, 0] and a.leaves[1:] == [[], [], [], []]


# --------------------------------------------------------------------------------- planted fault

PROPERTY = "no_leaf_twice_and_visit_sets"


def test_planted_fault_in_the_reference_is_found_minimized_and_replayed(tmp_path):
    """THE DEMO for another implementation: the reference with the single-sentinel flaw put back
    (tests/mutants.py, ``mutants:reference_without_the_fix``). A fuzz campaign on it (what
    ``trail fuzz --impl`` runs) finds it and writes a repro file that names the
    implementation; the minimizer reduces it to at most 10 nodes; the minimal repro fails
    against the faulty implementation it records and passes against the real reference."""
    from fuzz import campaign, minimize, repro
    from mutants import reference_without_the_fix as FAULTY
    from trail.topology import node_count

    assert protocol.spec_of(FAULTY) == "mutants:reference_without_the_fix"
    result = campaign.run_campaign(
        workers=0, properties=[PROPERTY], database=None, out_dir=tmp_path / "found", seed=3,
        strategy=SMALL, max_examples=800, min_round=800, round_seconds=1e9, shrink_seconds=5,
        stop_on_failure=True, impl=FAULTY)
    assert result.failures, f"the planted fault survived {result.examples} examples"
    failure = result.failures[0]
    assert "visits a leaf twice" in failure["message"], failure
    rec = repro.read(failure["path"])
    assert rec.impl == "mutants:reference_without_the_fix" and rec.answers
    assert all(c.impl == rec.impl for c, _ in rec.answers if c.algorithm != "brute")

    log = []
    m = minimize.minimize(rec.case, minimize.fails_like(PROPERTY, rec.case, impl=FAULTY), log=log.append,
                          max_seconds=120)
    small = m.case
    assert node_count(small.tree) <= 10, "\n".join(log)

    path = repro.save(small, PROPERTY, repro.capture(small, PROPERTY, impl=FAULTY), tmp_path / "minimal.json",
                      note="planted fault: the reference without the fix of the single-sentinel flaw",
                      found_with="tests/test_reference.py", impl=FAULTY)
    assert repro.read(path).impl == "mutants:reference_without_the_fix"
    passed, report = repro.replay(path)  # against the implementation the file records
    assert not passed and "visits a leaf twice" in report and "mutants:reference_without_the_fix" in report, report
    passed, report = repro.replay(path, impl="properties.reference:traversal")
    assert passed, report
    print(f"\nplanted fault found after {sum(result.examples.values())} examples; minimized to {node_count(small.tree)} "
          f"nodes, {len(small.triangles)} triangles, {len(small.origins)} rays in {m.seconds:.0f} s\n"
          + "\n".join(log))
