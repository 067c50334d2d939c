"""properties.protocol: how the theorems check any implementation. Argument validation, the
normalized answers, trail's own kernels through the protocol (the same bits as the harness),
naming implementations, the entry points (trail check/fuzz/replay --impl, the pytest entry
point) and repro files that record the implementation."""

from __future__ import annotations

import re

import numpy as np
import pytest

from properties import harness, protocol
from properties.reference import traversal as REF


class _Impl:
    culls = ("none",)
    queries = ("closest",)
    compare = "bitwise"
    t_tolerance = 0.0

    def __init__(self, **attrs):
        self.__dict__.update(attrs)

    def trace(self, bvh, rays, *, k, cull, query):  # pragma: no cover - never called here
        raise AssertionError


BAD_IMPLS = [
    ("no-trace", type("NoTrace", (), {})(), "has no trace"),
    ("culls-without-none", _Impl(culls=("distance",)), "must hold 'none'"),
    ("unknown-cull", _Impl(culls=("none", "sideways")), "culls="),
    ("queries-without-closest", _Impl(queries=("any",)), "must hold 'closest'"),
    ("unknown-compare", _Impl(compare="roughly"), "compare='roughly' is not one of"),
    ("prim-without-tolerance", _Impl(compare="prim"), "needs t_tolerance > 0"),
    ("negative-tolerance", _Impl(t_tolerance=-1.0), "t_tolerance=-1.0 must be"),
    ("watertight-not-a-bool", _Impl(watertight="yes"), "watertight='yes' must be True or False"),
    ("exactly-once-without-watertight", _Impl(exactly_once=True, queries=("closest", "all")),
     "exactly_once=True needs watertight=True"),
    ("exactly-once-without-all", _Impl(watertight=True, exactly_once=True), "needs the 'all' query"),
    ("unknown-tie-rule", _Impl(t_ties="nearest"), "t_ties='nearest' is not one of"),
    ("any-tie-bitwise", _Impl(t_ties="any"), "t_ties='any' with compare='bitwise'"),
    ("trace-batch-not-callable", _Impl(trace_batch=3), "trace_batch is not callable"),
]


@pytest.mark.parametrize("impl,message", [c[1:] for c in BAD_IMPLS], ids=[c[0] for c in BAD_IMPLS])
def test_validate_names_what_is_missing(impl, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        protocol.validate(impl)


@pytest.mark.parametrize("spec,message", [
    ("properties.reference", "expected MODULE:NAME"),
    ("no_such_module_xyz:thing", "cannot import no_such_module_xyz"),
    ("properties.reference:no_such_name", "has no attribute 'no_such_name'"),
])
def test_load_refuses_bad_names(spec, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        protocol.load(spec)


def test_every_implementation_in_the_repository_satisfies_the_protocol():
    for impl in (harness.TRAIL, REF):
        assert isinstance(impl, protocol.Traversal) and protocol.validate(impl) is impl
    assert protocol.spec_of(REF) == "properties.reference:traversal"
    assert protocol.spec_of(harness.TRAIL) == "properties.harness:TRAIL"
    assert protocol.load("properties.reference:traversal") is REF
    assert protocol.spec_of(None) is None


def _tiny():
    from trail.topology import from_topology

    tris = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 0, 2], [1, 0, 2], [0, 1, 2]],
                     [[0, 0, 3], [1, 0, 3], [0, 1, 3]]], np.float32)
    bvh = from_topology([(0,), [None, (1,), (2,)], None], tris, width=3)
    rays = protocol.Rays(np.float32([[0.2, 0.2, 0], [5, 5, 0]]), np.float32([[0, 0, 1], [0, 0, 1]]),
                         np.zeros(2, np.float32), np.full(2, np.inf, np.float32))
    return bvh, rays


def test_arrays_from_a_padded_bvh_cut_to_the_true_width():
    from trail.bvh import pad

    bvh, _ = _tiny()
    a = protocol.Arrays.from_bvh(pad(bvh, width=16, nodes=8), width=3)
    assert a.kind.shape == (8, 3) and a.lo.shape == (8, 3, 3) and a.kind.dtype == np.int8
    assert a.index.dtype == a.count.dtype == a.prim.dtype == np.int32 and a.tri.dtype == np.float32
    assert (a.width, a.depth, a.full_stack_size) == (3, 2, 4)
    with pytest.raises(ValueError, match="width=2: the BVH uses slots past it"):
        protocol.Arrays.from_bvh(bvh, width=2)


def test_trail_through_the_protocol_is_the_harness_bit_for_bit():
    bvh, rays = _tiny()
    a = protocol.Arrays.from_bvh(bvh)
    for k, cull in ((None, "distance"), (2, "parent")):
        got = protocol.run(harness.TRAIL, a, rays, k=k, cull=cull)
        want = harness.trace(bvh, rays.origins, rays.directions, algorithm="full" if k is None else "restart",
                             k=k or 0, cull=cull)
        for f in ("t", "prim", "u", "v", "leaves", "n_leaves"):
            assert np.array_equal(np.asarray(getattr(got, f)), np.asarray(getattr(want, f))), (k, cull, f)
        assert got.prim.tolist() == [0, -1]


def test_normalize_checks_shapes_and_pads_leaf_sequences():
    ok = protocol.Answer(t=np.float32([1, np.inf]), prim=np.int32([0, -1]), leaves=[[0, 3], []])
    r = protocol.normalize(ok, 2)
    assert r.leaves.tolist() == [[0, 3, -1], [-1, -1, -1]] and r.n_leaves.tolist() == [2, 0]
    assert r.u is None and r.stats.restarts is None and r.stats.steps is None
    bad = [(dict(t=np.float32([1])), r"Answer.t has shape \(1,\), expected \(2,\)"),
           (dict(prim=np.float32([0, 1])), "Answer.prim has dtype float32"),
           (dict(leaves=[[0]]), "holds 1 sequences for 2 rays"),
           (dict(leaves=None), "Answer.leaves is required"),
           (dict(steps=np.int32([1, 2, 3])), r"Answer.steps has shape \(3,\)")]
    for change, message in bad:
        fields = dict(t=ok.t, prim=ok.prim, leaves=ok.leaves) | change
        with pytest.raises(ValueError, match=message):
            protocol.normalize(protocol.Answer(**fields), 2)
    with pytest.raises(ValueError, match="expected properties.protocol.Answer"):
        protocol.normalize({"t": ok.t}, 2)


def test_run_refuses_what_an_implementation_does_not_declare():
    bvh, rays = _tiny()
    a = protocol.Arrays.from_bvh(bvh)
    with pytest.raises(ValueError, match="k=None .* only with cull 'none' or 'distance'"):
        protocol.run(REF, a, rays, k=None, cull="parent")
    with pytest.raises(ValueError, match="query='any' is not among"):
        protocol.run(_Impl(), a, rays, k=0, query="any")


def test_the_layout_diagram_in_the_docs_is_the_protocols():
    import pathlib

    def block(text):
        return text.split("# layout-diagram-begin")[1].split("# layout-diagram-end")[0]

    doc = pathlib.Path(__file__).resolve().parents[1] / "docs" / "byo-traversal.md"
    lines = lambda s: [x.strip() for x in block(s).strip().splitlines()]  # noqa: E731
    assert lines(doc.read_text()) == lines(protocol.__doc__)


# --------------------------------------------------------------------------------- entry points

def test_trail_check_with_an_implementation(capsys):
    from trail.cli import main

    assert main(["check", "--impl", "properties.reference:traversal", "--examples", "3",
                 "--property", "terminates_within_bound"]) == 0
    assert "implementation properties.reference:traversal" in capsys.readouterr().out
    assert main(["check", "--impl", "properties.reference:nope", "--examples", "1"]) == 2
    assert main(["fuzz", "--impl", "nope_module:x", "--minutes", "1"]) == 2


def test_runner_does_not_run_a_theorem_that_takes_no_implementation(monkeypatch):
    import io

    from properties import runner

    monkeypatch.setitem(runner.ALL, "trail_only", (lambda case: None, "tree"))
    out = io.StringIO()
    tally = runner.run_theorem("trail_only", examples=1, seconds=None, impl=REF, out=out)
    assert tally.examples == 0 and "not stated for other implementations" in out.getvalue()


def test_pytest_entry_point_generates_one_test_per_theorem():
    from properties import theorems as T
    from properties.testing import theorem_tests

    test = theorem_tests("properties.reference:traversal", examples=2, meshes=False, hard=False)
    (mark,) = [m for m in test.pytestmark if m.name == "parametrize"]
    assert list(mark.args[1]) == list(T.THEOREMS)
    test("fixed_interval_same_visits")  # runs 2 examples against the reference; raises on failure
    with pytest.raises(ValueError, match="not among"):
        theorem_tests(REF, theorems=["no_such_theorem"])


def test_repro_records_the_implementation_and_replays_against_it(tmp_path, capsys):
    from fuzz import repro, replay_cli
    from properties.strategies import Case
    from trail.topology import from_topology

    tris = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 0, 2], [1, 0, 2], [0, 1, 2]]], np.float32)
    tree = [(0,), (1,)]
    o, d = np.float32([[0.2, 0.2, 0]]), np.float32([[0, 0, 1]])
    case = Case(width=2, k=0, tree=tree, triangles=tris, slack=0.0, shape="hand", geometry="hand",
                origins=o, directions=d, tmin=np.zeros(1, np.float32), tmax=np.full(1, np.inf, np.float32),
                ray_kinds=("hand",), bvh=from_topology(tree, tris, width=2))
    name = "closest_hit_bit_identical"
    path = repro.save(case, name, repro.capture(case, name, impl=REF), tmp_path / "r.json", impl=REF)
    rec = repro.read(path)
    assert rec.impl == "properties.reference:traversal" and rec.version == repro.VERSION
    labels = [c.label for c, _ in rec.answers]
    assert all(c.impl == rec.impl for c, _ in rec.answers if c.algorithm != "brute"), labels
    stored = dict(rec.answers)  # reference answers carry float64 t, no prim_tests
    assert any(a["t"].dtype == np.float64 for a in stored.values())
    passed, report = repro.replay(path)
    assert passed and "implementation properties.reference:traversal" in report, report
    passed, report = repro.replay(path, impl="properties.harness:TRAIL")
    assert passed and "implementation properties.harness:TRAIL" in report, report
    assert replay_cli.run_from_args(replay_cli.add_arguments(__import__("argparse").ArgumentParser())
                                    .parse_args([str(path)])) == 0
    assert "1 passed, 0 failed" in capsys.readouterr().out


def test_the_intersector_declaration_and_its_defaults():
    assert protocol.intersector_of(_Impl()) == {"watertight": False, "exactly_once": False,
                                                "t_ties": "smaller-prim"}
    assert protocol.intersector_of(harness.TRAIL) == {"watertight": True, "exactly_once": True,
                                                      "t_ties": "smaller-prim"}
    assert protocol.intersector_of(harness.Trail("moller-trumbore"))["watertight"] is False
    assert protocol.declares(REF, "watertight") and not protocol.declares(REF, "exactly_once")
    ok = _Impl(watertight=True, exactly_once=True, queries=("closest", "all"), compare="prim",
               t_tolerance=1e-5, t_ties="any")
    assert protocol.validate(ok) is ok


def test_run_batch_is_the_loop_over_trace_and_run_prefers_trace_batch():
    """run_batch without trace_batch: one run per tree, concatenated; with it, one call; and
    run() (what trail check and fuzz call) goes through trace_batch when there is one."""
    from trail.topology import from_topology

    tris = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 0, 2], [1, 0, 2], [0, 1, 2]]], np.float32)
    a = protocol.Arrays.from_bvh(from_topology([(1,), (0,)], tris, width=2))
    b = protocol.Arrays.from_bvh(from_topology([(0,), (1,)], tris, width=2))
    r1 = protocol.Rays(np.float32([[0.2, 0.2, 0]]), np.float32([[0, 0, 1]]), np.zeros(1, np.float32),
                       np.full(1, np.inf, np.float32))
    r2 = protocol.Rays(np.float32([[0.2, 0.2, 0], [5, 5, 0]]), np.float32([[0, 0, 1], [0, 0, 1]]),
                       np.zeros(2, np.float32), np.full(2, np.inf, np.float32))
    got = protocol.run_batch(REF, [a, b], [r1, r2], k=0)
    one = [protocol.run(REF, a, r1, k=0), protocol.run(REF, b, r2, k=0)]
    assert got.prim.tolist() == [0, 0, -1] and got.t.tolist() == [1.0, 1.0, np.inf]
    assert got.n_leaves.tolist() == one[0].n_leaves.tolist() + one[1].n_leaves.tolist()
    assert got.leaves[0, :got.n_leaves[0]].tolist() == one[0].leaves[0, :one[0].n_leaves[0]].tolist()

    calls = []

    class Batched(type(REF)):
        def trace(self, *a, **kw):  # pragma: no cover - run() must not call it
            raise AssertionError("trace called although trace_batch exists")

        def trace_batch(self, bvhs, rays, **kw):
            calls.append(len(bvhs))
            parts = [type(REF).trace(self, x, r, **kw) for x, r in zip(bvhs, rays)]
            return protocol.Answer(t=np.concatenate([p.t for p in parts]),
                                   prim=np.concatenate([p.prim for p in parts]),
                                   leaves=[s for p in parts for s in p.leaves])

    impl = Batched()
    assert protocol.run(impl, a, r1, k=0).prim.tolist() == [0] and calls == [1]
    assert protocol.run_batch(impl, [a, b], [r1, r2], k=None).prim.tolist() == [0, 0, -1] and calls == [1, 2]
    with pytest.raises(ValueError, match="returned list"):
        impl.trace_batch = lambda *x, **kw: []
        protocol.run_batch(impl, [a], [r1], k=0)
