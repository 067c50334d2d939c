"""trail prove --impl: the bounded-exhaustive prover against an external implementation of
properties.protocol (properties.exhaustive.ProtocolTraversal). The implementation is Python,
so these run a prefix of the tiny bounds (--limit); the enumeration is smallest first, so the
prefix holds the smallest trees, where the planted fault already shows."""

import argparse
import json

import numpy as np
import pytest

from fuzz import repro
from mutants import reference_without_the_fix as FAULTY
from properties import exhaustive as E
from properties import protocol, reference

TINY = E.BOUNDS["tiny"]


def _args(*argv):
    return E.add_arguments(argparse.ArgumentParser()).parse_args(list(argv))


def test_the_reference_passes_a_prefix_of_the_tiny_bounds():
    table, found = E.prove(TINY, traversal=E.ProtocolTraversal(reference.traversal), limit=3000)
    assert found == []
    assert table.configurations >= 3000
    # every theorem judged something (no_restart only where k >= F's stack use)
    assert all(table.judged[t] > 0 for t in E.THEOREMS)
    assert table.judged["closest_hit"] == table.configurations


def test_the_adapter_hands_the_protocol_layout_and_reads_the_answers_back():
    bucket = E.bucket_of(TINY)
    shape = ((None, E.MISS), (None, 1))  # [[- miss] [- leaf1]]: 12 configurations, hits at t = 0 and 1
    geo = E.geometries(E.layout(shape).skeleton, TINY.values, TINY.prim_orders)
    batch = E.realise(shape, geo, TINY.values, bucket)
    res = E.ProtocolTraversal(reference.traversal)(batch, bucket, TINY.ks)
    # the reference's full stack gives every configuration's own answer (float64, exact here)
    assert np.array_equal(res.brute.t, batch.expect_t.astype(np.float64))
    assert np.array_equal(res.brute.prim, batch.expect_prim)
    assert res.restart.t.shape == (len(batch.width), len(TINY.ks), 3, 3)
    fails = E.check(res, batch, TINY.ks, t_tolerance=reference.traversal.t_tolerance)
    assert not any(m.any() for m in fails.values())
    # the configuration's answer against the implementation's F: by primitive, t within the
    # declared tolerance (relative); off by more, closest_hit fails
    hit = np.isfinite(batch.expect_t) & (batch.expect_t > 0)
    assert hit.any()
    for scale, failing in ((1 + 1e-3, True), (1 + 1e-6, False)):
        moved = batch._replace(expect_t=np.where(hit, batch.expect_t * np.float32(scale),
                                                 batch.expect_t).astype(np.float32))
        got = E.check(res, moved, TINY.ks, t_tolerance=1e-5)["closest_hit"].any(axis=(1, 2, 3))
        assert (got == (hit & failing)).all()
    # bitwise (t_tolerance 0) takes no ulp
    moved = batch._replace(expect_t=np.where(hit, np.nextafter(batch.expect_t, np.float32(np.inf)),
                                             batch.expect_t).astype(np.float32))
    assert (E.check(res, moved, TINY.ks)["closest_hit"].any(axis=(1, 2, 3)) == hit).all()


class ClosestOnly(reference.Reference):
    """The reference declaring less: no parent culling, closest-hit queries only."""

    culls = ("none", "distance")
    queries = ("closest",)


class NoDistance(reference.Reference):
    culls = ("none",)
    queries = ("closest", "any")


@pytest.mark.parametrize("impl", [ClosestOnly(), NoDistance()], ids=["closest-only", "no-distance"])
def test_an_implementation_is_asked_only_what_it_declares(impl):
    asked = set()
    trace = impl.trace

    def spy(bvh, rays, *, k, cull="none", query="closest"):
        asked.add((k is None, cull, query))
        return trace(bvh, rays, k=k, cull=cull, query=query)

    impl.trace = spy
    table, found = E.prove(TINY, traversal=E.ProtocolTraversal(impl), limit=500)
    assert found == [] and table.configurations >= 500
    assert {(c, q) for _, c, q in asked} == {(c, q) for c in impl.culls for q in impl.queries}
    assert (True, "parent", "closest") not in asked


def test_the_planted_fault_is_found_and_its_repro_replays_against_the_faulty_impl(tmp_path, capsys):
    assert protocol.spec_of(FAULTY) == "mutants:reference_without_the_fix"
    rc = E.run_from_args(_args("--bounds", "tiny", "--impl", "mutants:reference_without_the_fix",
                               "--limit", "2000", "--repro-dir", str(tmp_path)))
    out = capsys.readouterr().out
    assert rc == 1 and "COUNTEREXAMPLE (visit_sets)" in out
    path = tmp_path / "prove-tiny-visit_sets-reference_without_the_fix.json"
    rec = json.loads(path.read_text())
    assert rec["impl"] == "mutants:reference_without_the_fix"
    assert rec["property"] == "no_leaf_twice_and_visit_sets" and rec["expect"] == "fail"
    assert "--impl mutants:reference_without_the_fix" in rec["origin"]["found_with"]
    ok, report = repro.replay(path)  # against the implementation the file records
    assert not ok, report
    ok, report = repro.replay(path, impl="properties.reference:traversal")  # the fixed one
    assert ok, report


def test_workers_give_the_same_counterexamples_and_counts():
    # --all (stop_at_first=False): every batch up to the limit runs; the two runs must agree on
    # every count and on each theorem's first counterexample
    def run(workers):
        return E.prove(TINY, traversal=E.ProtocolTraversal(FAULTY), stop_at_first=False,
                       limit=2500, workers=workers)

    (t1, f1), (t2, f2) = run(1), run(2)
    assert f1 and [c.theorem for c in f1] == [c.theorem for c in f2]
    for a, b in zip(f1, f2):
        assert (a.shape, a.rank, a.k, a.cull, a.query) == (b.shape, b.rank, b.k, b.cull, b.query)
        assert np.array_equal(a.entries, b.entries) and np.array_equal(a.hits, b.hits)
    assert t1.configurations == t2.configurations >= 2500 and t1.judged == t2.judged
    assert [r[:4] for r in t1.rows] == [r[:4] for r in t2.rows]
    with pytest.raises(ValueError, match="workers"):
        E.prove(TINY, traversal=E.ProtocolTraversal(FAULTY), workers=0)


def test_a_theorem_that_judges_nothing_is_not_proved(tmp_path, capsys):
    """Width 4, depth 1: the full stack holds depth * (N - 1) = 3 entries, more than any k =
    0 ... 2 of these bounds. Without a reported max_stack the precondition of no_restart (k >=
    F's stack use) never holds, so it judges nothing, and the run fails instead of calling that
    a proof; the reference, which reports max_stack, is judged and proved on the same bounds."""
    bounds = ["--bounds", "tiny", "--min-width", "4", "--max-width", "4", "--max-depth", "1",
              "--max-leaves", "2", "--repro-dir", str(tmp_path)]
    rc = E.run_from_args(_args(*bounds, "--impl", "conformance:reference_0"))
    out = capsys.readouterr().out
    assert rc == 1 and "NOT JUDGED: theorem no_restart judged no configuration" in out, out
    assert "PROVED" not in out
    rc = E.run_from_args(_args(*bounds, "--impl", "properties.reference:traversal"))
    out = capsys.readouterr().out
    assert rc == 0 and "PROVED for every configuration within the bounds" in out, out


def test_the_limit_ends_the_run_at_the_shape_that_reaches_it():
    table, found = E.prove(TINY, traversal=E.ProtocolTraversal(reference.traversal), limit=20)
    assert found == [] and table.configurations == 21  # [- leaf1] (3 configurations) ends at 21
    with pytest.raises(ValueError, match="limit=0 must be >= 1"):
        E.prove(TINY, traversal=E.ProtocolTraversal(reference.traversal), limit=0)


def test_t_ties_any_accepts_either_primitive_at_a_tie():
    """The intersector's tie rule: with t_ties="smaller-prim" (the default) a configuration
    whose two leaves are hit at one t must answer the smaller prim; with "any" the larger one
    is accepted too, and a primitive hit farther away never is."""
    bucket = E.bucket_of(TINY)
    shape = (1, 1)  # [leaf1 leaf1]: two triangles, hit at values 0 or 1 each
    geo = E.geometries(E.layout(shape).skeleton, TINY.values, TINY.prim_orders)
    batch = E.realise(shape, geo, TINY.values, bucket)
    res = E.ProtocolTraversal(reference.traversal)(batch, bucket, TINY.ks)
    tie = (geo.hits[:, 0] == geo.hits[:, 1]) & (geo.hits[:, 0] < TINY.values)
    farther = (geo.hits[:, 0] != geo.hits[:, 1]) & (geo.hits.max(axis=1) < TINY.values)
    assert tie.any() and farther.any()
    other = np.where(batch.expect_prim == 0, 1, 0).astype(np.int32)  # the other triangle's prim
    def swap(runs):  # the implementation answering the other triangle, in every traversal
        sel = (tie | farther).reshape((-1,) + (1,) * (runs.prim.ndim - 1))
        o = other.reshape(sel.shape)
        return runs._replace(prim=np.where(sel & (runs.prim >= 0), o, runs.prim))

    swapped = E.Results(swap(res.brute), swap(res.full), swap(res.restart))

    def failing(t_ties):
        return E.check(swapped, batch, TINY.ks, t_tolerance=1e-5, t_ties=t_ties)["closest_hit"].any(axis=(1, 2, 3))

    assert (failing("smaller-prim") == (tie | farther)).all()
    assert (failing("any") == farther).all()
