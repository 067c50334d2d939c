"""The worked C-ABI example (properties/c_abi): short_stack.c compiled with the machine's C
compiler into a temporary folder, then checked by every theorem through ctypes. Skipped, with
the reason, where no compiler exists."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, seed, settings

from properties import c_abi, protocol
from properties import strategies as S
from properties import theorems as T

pytestmark = pytest.mark.skipif(c_abi.compiler() is None,
                                reason="no C compiler ($CC, cc or gcc) on this machine: the C-ABI "
                                       "example is compiled at test time")


@pytest.fixture(scope="module")
def impl(tmp_path_factory):
    return c_abi.CTraversal(c_abi.build(tmp_path_factory.mktemp("c_abi")))


@pytest.mark.parametrize("name", sorted(T.THEOREMS))
def test_c_traversal_holds_theorem(impl, name):
    theorem = T.THEOREMS[name]

    @seed(13)
    @settings(max_examples=40, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(S.cases(max_nodes=12, max_depth=12))
    def check(case):
        theorem(case, impl=impl)

    check()


def test_c_traversal_agrees_with_embree(impl):
    @seed(2)
    @settings(max_examples=4, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(S.mesh_cases(meshes=("bunny", "fandisk"), max_rays=16))
    def check(case):
        assert "mismatch" not in T.agrees_with_embree(case, impl=impl)

    check()


def test_loads_by_name_and_declares_what_it_implements():
    impl = protocol.load("properties.c_abi:CTraversal")
    assert protocol.spec_of(impl) == "properties.c_abi:CTraversal"
    assert impl.culls == ("none", "distance") and impl.compare == "prim" and not impl.watertight
    with pytest.raises(ValueError, match="cull='parent' is not among"):
        protocol.run(impl, None, None, k=0, cull="parent")


def test_same_answers_as_the_reference_on_a_hand_made_tree(impl):
    """Two leaves one behind the other: both implementations give the near hit, R(0) restarts
    once and never visits the far leaf, F visits both."""
    from properties.reference import traversal as ref
    from trail.topology import from_topology

    tris = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 0, 2], [1, 0, 2], [0, 1, 2]]], np.float32)
    bvh = protocol.Arrays.from_bvh(from_topology([(1,), (0,)], tris, width=2))
    rays = protocol.Rays(np.float32([[0.2, 0.2, 0]]), np.float32([[0, 0, 1]]), np.zeros(1, np.float32),
                         np.full(1, np.inf, np.float32))
    for k, leaves, restarts in ((None, [1, 0], 0), (0, [1], 1)):
        for im in (impl, ref):
            a = protocol.run(im, bvh, rays, k=k)
            assert a.prim.tolist() == [0] and float(a.t[0]) == 1.0, im
            assert a.leaves[0, :a.n_leaves[0]].tolist() == leaves and a.stats.restarts.tolist() == [restarts], im


def test_trace_batch_is_trace_tree_by_tree(impl):
    """The C example's batched entry point (one call, trees of mixed widths and depths, several
    rays each) answers exactly what trace() answers per tree, for every k, cull and query."""
    from hypothesis import strategies as st

    @seed(5)
    @settings(max_examples=10, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(S.cases(max_nodes=10, max_depth=6), min_size=1, max_size=4))
    def check(cases):
        bvhs, rays = [protocol.arrays_of(c) for c in cases], [protocol.rays_of(c) for c in cases]
        for k in (None, 0, 2):
            for cull in impl.culls:
                for query in impl.queries:
                    got = impl.trace_batch(bvhs, rays, k=k, cull=cull, query=query)
                    want = [impl.trace(b, r, k=k, cull=cull, query=query) for b, r in zip(bvhs, rays)]
                    for f in ("t", "prim", "n_leaves", "steps", "restarts", "max_stack", "n_hits", "exhausted"):
                        np.testing.assert_array_equal(getattr(got, f), np.concatenate([getattr(w, f) for w in want]),
                                                      err_msg=f"{f} k={k} {cull} {query}")
                    at = 0
                    for w in want:
                        for i in range(len(w.t)):
                            n = min(int(w.n_leaves[i]), w.leaves.shape[1])
                            assert got.leaves[at, :n].tolist() == w.leaves[i, :n].tolist()
                            at += 1

    check()


def test_moller_trumbore_declared_watertight_is_found_with_one_cell_and_one_ray(tmp_path, capsys):
    """The planted over-promise: the C example (Moller-Trumbore) declaring watertight and
    exactly once fails the square's theorem, minimized to one cell (two triangles) and the one
    ray through the diagonal that it counts twice; the honest C example is told the theorem
    is not stated for it."""
    from trail.cli import main

    rc = main(["check", "--impl", "mutants:CDeclaredWatertight", "--property", "conformance_square_hits_once",
               "--examples", "20", "--repro-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 1 and "FAILED conformance_square_hits_once (mutants:CDeclaredWatertight)" in out, out
    assert "counts 2 hits on ray 0 (pixel/square/diagonal)" in out, out
    assert "tree square/1x1, 1 node, 2 triangles, 1 ray" in out, out
    rc = main(["check", "--impl", "properties.c_abi:CTraversal", "--property", "conformance_square_hits_once",
               "--property", "rays_from_inside_hit", "--examples", "2", "--repro-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0 and out.count("does not declare watertight=True: not run") == 2, out


def test_moller_trumbore_declared_watertight_misses_from_inside_a_cube(tmp_path, capsys):
    """On closed meshes: a ray from inside the smallest mesh (one cube, 12 triangles) slips
    through an edge, reduced to that one ray."""
    from trail.cli import main

    rc = main(["check", "--impl", "mutants:CDeclaredWatertight", "--property", "rays_from_inside_hit",
               "--examples", "30", "--repro-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 1 and "from inside the closed mesh" in out, out
    assert "tree cad/1x1x1" in out and "12 triangles, 1 ray" in out, out


def test_the_pytest_entry_point_skips_what_it_does_not_declare():
    """properties.testing.theorem_tests: a theorem stated for watertight is skipped, with the
    reason, for the C example, and run (and failed) for it declared watertight."""
    from properties.testing import theorem_tests

    test = theorem_tests("properties.c_abi:CTraversal", examples=2, theorems=["conformance_square_hits_once"])
    with pytest.raises(pytest.skip.Exception, match="declare watertight=True"):
        test("conformance_square_hits_once")
    test = theorem_tests("mutants:CDeclaredWatertight", examples=20, theorems=["conformance_square_hits_once"])
    with pytest.raises(AssertionError, match="through the tessellated square"):
        test("conformance_square_hits_once")
