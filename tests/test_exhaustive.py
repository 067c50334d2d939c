"""Bounded-exhaustive equivalence (properties/exhaustive.py, `trail prove`): the enumeration is
complete up to its documented symmetry reduction, every configuration is realised exactly as
intended, the real kernels pass, and every planted fault of tests/mutants.py is found at the CI
bounds with a smallest counterexample.

Every traversal here runs in one compiled program (the ci and tiny bounds share a bucket and
the default chunk), plus one per planted fault."""

from __future__ import annotations

import itertools
import json
import os

import jax.numpy as jnp
import numpy as np
import pytest

from mutants import MUTANTS, PROVED_IN_CI
from properties import exhaustive as X
from properties import harness
from properties.reported import bits_of
from trail import intersect

TINY, CI = X.BOUNDS["tiny"], X.BOUNDS["ci"]
# The ci bounds at N = 2: what the tests prove in CI. Each (N, k, cull, query) is a program of
# its own (as in a user's call), about 8 s of CPU to compile on the development VM, so CI
# compiles N = 2's 42 once (JAX's persistent cache shares them between the xdist workers);
# `trail prove` and TRAIL_LONG=1 run N = 3 too.
CI_N2 = X.Bounds("ci", 2, 2, CI.max_depth, CI.max_leaves, CI.max_triangles, CI.values, CI.prim_orders)


# ------------------------------------------------------------------------- bounds and counts

@pytest.mark.parametrize("kw, message", [
    (dict(min_width=1), "min_width=1 is below 2"),
    (dict(max_width=17), "max_width=17 is above 16"),
    (dict(min_width=4, max_width=3), "min_width=4 is larger than max_width=3"),
    (dict(max_depth=0), "max_depth=0 is outside"),
    (dict(max_leaves=0), "max_leaves=0 is outside"),
    (dict(max_triangles=5), "max_triangles=5 is outside"),
    (dict(values=0), "values=0 is outside"),
    (dict(prim_orders=3), "prim_orders=3 must be 1 or 2"),
], ids=lambda x: x if isinstance(x, str) else None)
def test_bad_bounds_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        X.Bounds("bad", **kw)


def test_preset_counts():
    """The counts the README states."""
    assert X.count(TINY) == 84_859
    assert X.count(CI) == 1_346_653
    assert X.count(X.BOUNDS["values3"]) == 501_374


def test_shapes_come_smallest_first_and_are_distinct():
    ss = X.shapes(CI)
    keys = [X.shape_key(s) for s in ss]
    assert keys == sorted(keys)
    assert len(set(ss)) == len(ss)
    assert all(X.shape_key(s).depth <= CI.max_depth and X.shape_key(s).leaves <= CI.max_leaves for s in ss)
    assert {len(s) for s in ss} == {2, 3}


def _canonical(entries, hits, order, skeleton, values):
    """The enumerated representative of a raw assignment (the module docstring's reductions 1,
    2 and 4), or None when the raw assignment breaks a constraint (not a configuration)."""
    parents, leaves = skeleton
    for i, p in enumerate(parents):
        if p >= 0 and entries[i] < entries[p]:
            return None
    j = 0
    for h, c in leaves:
        for v in hits[j:j + c]:
            if v < values and v < entries[h]:
                return None
        j += c
    used = sorted({*entries, *(v for v in hits if v < values)})
    rank = {v: i for i, v in enumerate(used)}
    e = tuple(rank[v] for v in entries)
    hv = [rank[v] if v < values else values for v in hits]
    out, j, per_leaf = [], 0, []
    for h, c in leaves:
        own = sorted(hv[j:j + c])
        out += own
        per_leaf.append({v for v in own if v < values})
        j += c
    tie = any(a & b for a, b in itertools.combinations(per_leaf, 2))
    return e, tuple(out), order if tie else 0


@pytest.mark.parametrize("skeleton", [
    ((-1, -1, -1), ((0, 1), (1, 1), (2, 1))),  # three hit leaves at the root
    ((-1, 0, 0), ((1, 2), (2, 1))),  # a node holding a 2-leaf and a 1-leaf
    ((-1, -1, 1), ((0, 1), (2, 2))),  # a leaf, and a node holding a 2-leaf
    ((-1, 0), ((1, 3),)),  # a chain to one 3-leaf
], ids=["three-leaves", "node-of-two-leaves", "leaf-and-node", "chain"])
def test_every_configuration_is_enumerated_once(skeleton):
    """Completeness of the enumeration up to its symmetry reduction: every raw assignment of
    values 0...V-1 (entries), 0...V (triangles, V = missed) and both primitive orders that is a
    configuration maps to exactly one enumerated representative, and every representative is
    one of them (none is invented, none appears twice)."""
    values = 3
    geo = X.geometries(skeleton, values, 2)
    enumerated = [(tuple(e), tuple(h), int(o)) for e, h, o in zip(geo.entries.tolist(),
                                                                 geo.hits.tolist(), geo.order)]
    assert len(set(enumerated)) == len(enumerated)
    h, t = len(skeleton[0]), sum(c for _, c in skeleton[1])
    reached = set()
    for e in itertools.product(range(values), repeat=h):
        for hv in itertools.product(range(values + 1), repeat=t):
            for o in (0, 1):
                c = _canonical(e, hv, o, skeleton, values)
                if c is not None:
                    reached.add(c)
    assert reached == set(enumerated)


# ------------------------------------------------------------------------- realisation

def test_realisation_is_the_topology_and_the_kernels_see_the_configuration():
    """For every shape of the tiny bounds and up to 12 configurations each (values as in the CI
    bounds): the kernels' own box and triangle tests give exactly the configuration's entries
    (hit slots), misses (EMPTY and MISS slots) and hit distances; and for 2 of them the batch
    arrays equal what trail.topology.from_topology builds from case_of's topology, triangles
    and slack (so the validator accepts them)."""
    bucket = X.bucket_of(CI)
    ray = intersect.make_ray(jnp.asarray(X.ORIGIN), jnp.asarray(X.DIRECTION), jnp.float32(0),
                             jnp.float32(jnp.inf))
    rng = np.random.default_rng(0)
    parts, picks = [], []
    for shape in X.shapes(TINY):
        geo = X.geometries(X.layout(shape).skeleton, CI.values, CI.prim_orders)
        pick = rng.choice(len(geo.order), size=min(12, len(geo.order)), replace=False)
        parts.append(X.take(X.realise(shape, geo, CI.values, bucket), pick))
        picks.append((shape, geo, pick))
    batch = X.concat(parts)
    # the kernels' box test on every slot, the triangle test on every row, all at once
    t_entry, hit = intersect.box_entry(ray, jnp.asarray(batch.lo.reshape(-1, 3)),
                                       jnp.asarray(batch.hi.reshape(-1, 3)), jnp.float32(jnp.inf))
    t_entry = np.asarray(t_entry).reshape(batch.kind.shape)
    hit = np.asarray(hit).reshape(batch.kind.shape)
    tt, _, _ = intersect.triangles(ray, jnp.asarray(batch.tri.reshape(-1, 3, 3)), "watertight")
    tt = np.asarray(tt).reshape(batch.tri.shape[:2])
    at, checked = 0, 0
    for (shape, geo, pick), part in zip(picks, parts):
        lay = X.layout(shape)
        sl = slice(at, at + len(pick))
        at += len(pick)
        want_hit = np.zeros(batch.kind.shape[1:], bool)
        for i, (row, s, _) in enumerate(lay.hit):
            want_hit[row, s] = True
            assert (t_entry[sl, row, s] == geo.entries[pick, i]).all()
        assert (hit[sl] == want_hit).all(), X.describe_shape(shape)
        rows = [first + j for _, first, c in lay.leaves for j in range(c)]
        want = np.where(geo.hits[pick] >= CI.values, np.inf, geo.hits[pick]).astype(np.float32)
        assert (tt[sl][:, rows] == want).all()
        others = [r for r in range(bucket.rows) if r not in rows]
        assert (tt[sl][:, others] == np.inf).all()
        for j in range(min(2, len(pick))):
            i = pick[j]
            case = X.case_of(shape, geo.entries[i], geo.hits[i], geo.order[i], 0, CI.values)
            a = case.bvh.to_numpy()
            m, w, p = a["kind"].shape[0], a["kind"].shape[1], a["tri"].shape[0]
            for f in ("lo", "hi", "kind", "index", "count"):
                assert (getattr(part, f)[j][:m, :w] == a[f]).all(), f
            assert (part.lo[j][m:] == np.inf).all() and (part.kind[j][:, w:] == 0).all()
            assert (part.tri[j][:p] == a["tri"]).all() and (part.prim[j][:p] == a["prim"]).all()
            assert (part.prim[j][p:] == -1).all()
            checked += 1
    assert checked > 1000 and at > 10_000


def test_symmetry_reduction_changes_no_behaviour():
    """Raw assignments that the enumeration skips (gaps in the values, unsorted leaves, the
    reversed primitive order without a cross-leaf tie) behave as their representative: the
    same visited leaves, steps, restarts, stack use and hit counts in every traversal, t
    relabelled, the hit in the same leaf."""
    bounds = CI
    bucket = X.bucket_of(bounds, 2)
    shape = (1, (1, 1))  # a leaf and a node of two leaves: width 2, depth 2
    lay = X.layout(shape)
    raws, reps = [], []
    for e in itertools.product(range(3), repeat=len(lay.hit)):
        for hv in itertools.product(range(4), repeat=lay.rows):
            for o in (0, 1):
                c = _canonical(e, hv, o, lay.skeleton, 3)
                if c is not None and c != (e, hv, o):
                    raws.append((e, hv, o))
                    reps.append(c)
    assert len(raws) > 500
    def batch_of(items):
        geo = X.Geometry(np.array([x[0] for x in items], np.int8), np.array([x[1] for x in items], np.int8),
                         np.array([x[2] for x in items], np.int8), np.zeros(len(items), np.int8))
        return X.realise(shape, geo, 3, bucket)
    traversal = X.KernelTraversal()
    ra, rb = (traversal(batch_of(x), bucket, bounds.ks) for x in (raws, reps))
    ran = {"full": traversal.declared[:2], "restart": np.broadcast_to(traversal.declared,
                                                                      (len(bounds.ks), 3, 3))}
    for which in ran:  # the variants that ran (the others are blank)
        runs_a, runs_b = getattr(ra, which), getattr(rb, which)
        for f in ("leaves", "n_leaves", "steps", "restarts", "max_stack", "n_hits", "exhausted"):
            assert (getattr(runs_a, f)[:, ran[which]] == getattr(runs_b, f)[:, ran[which]]).all(), f
    for i, ((e, hv, _), (ce, chv, _)) in enumerate(zip(raws, reps)):
        rel = {int(c): int(v) for c, v in zip((*ce, *chv), (*e, *hv)) if v < 3}
        for which in ran:
            a, b, m = getattr(ra, which), getattr(rb, which), ran[which]
            tb = b.t[i][m]
            assert (a.t[i][m] == np.array([rel[int(x)] if np.isfinite(x) else np.inf for x in tb])).all()
            leaf = lambda p, o: -1 if p < 0 else (p if o == 0 else lay.rows - 1 - p)
            la = [leaf(p, raws[i][2]) for p in a.prim[i][m]]
            lb = [leaf(p, reps[i][2]) for p in b.prim[i][m]]
            owner = {r: first for _, first, c in lay.leaves for r in range(first, first + c)}
            owner[-1] = -1
            assert [owner[x] for x in la] == [owner[x] for x in lb]


# ------------------------------------------------------------------------- the real kernels

def test_real_kernels_pass_and_the_checks_can_fail():
    """The first 15,000 configurations of the CI bounds at N = 2 hold every theorem; the same results
    with one planted difference each fail exactly the theorem that reads it, on that
    configuration only."""
    table, found = X.prove(CI_N2, limit=15_000)
    assert found == [] and table.configurations >= 15_000
    assert all(table.judged[t] == table.configurations for t in X.THEOREMS if t != "no_restart")
    assert 0 < table.judged["no_restart"] <= table.configurations
    # the checks as functions of plain numpy results
    bucket = X.bucket_of(CI, 2)
    shape = (1, (1, 1))
    geo = X.geometries(X.layout(shape).skeleton, CI.values, CI.prim_orders)
    batch = X.realise(shape, geo, CI.values, bucket)
    traversal = X.KernelTraversal()
    res = traversal(batch, bucket, CI.ks)
    dec = traversal.declared  # the variants that ran (the public functions')
    assert not any(v.any() for v in X.check(res, batch, CI.ks, declared=dec).values())
    i = int(np.flatnonzero(res.brute.prim >= 0)[0])

    def planted(which, f, change):
        runs = getattr(res, which)
        arr = getattr(runs, f).copy()
        change(arr)
        return res._replace(**{which: runs._replace(**{f: arr})})

    def t_up(a):
        a[i, 2, 1, 0] = np.nextafter(a[i, 2, 1, 0], np.float32(np.inf))

    def twice(a):
        a[i, 0, 0, 0, 1] = a[i, 0, 0, 0, 0]

    def restarted(a):
        a[i, -1, 0, 0] += 1

    def any_hit_lost(a):
        a[i, 1, 0, 1] = -1

    def looped(a):
        a[i, 0, 2, 0] = True

    cases = [("restart", "t", t_up, "closest_hit"), ("restart", "prim", any_hit_lost, "fixed_interval"),
             ("restart", "exhausted", looped, "termination"), ("restart", "restarts", restarted, "no_restart")]
    for which, f, change, theorem in cases:
        fails = X.check(planted(which, f, change), batch, CI.ks, declared=dec)
        bad = {t for t, v in fails.items() if v.any()}
        assert theorem in bad, (f, bad)
        assert all(np.flatnonzero(v.any(axis=(1, 2, 3))).tolist() == [i] for v in fails.values() if v.any())
    n = res.restart.n_leaves.copy()
    n[i, 0, 0, 0] = max(2, n[i, 0, 0, 0])
    leaves = res.restart.leaves.copy()
    twice(leaves)
    bad = res._replace(restart=res.restart._replace(leaves=leaves, n_leaves=n))
    assert X.check(bad, batch, CI.ks, declared=dec)["visit_sets"][i, 0, 0, 0]


def test_the_forest_gives_the_harness_drivers_bits():
    """trail prove runs each batch as a forest through the public program (each tree its own
    root, every setting static); the harness runs one tree at a time, width, k, cull and query
    traced over a 16-wide padding. The same body, two drivers: on a sample of configurations of
    both widths every field agrees (t, u, v as bits; leaf ids in the tree's own rows)."""
    for width in (2, 3) if os.environ.get("TRAIL_LONG") else (2,):  # N = 3: 42 more programs
        bk = X.bucket_of(TINY, width)
        shapes = [s for s in X.shapes(TINY) if len(s) == width][::7][:6]
        picked = []
        for s in shapes:
            g = X.geometries(X.layout(s).skeleton, TINY.values, TINY.prim_orders)
            picked += [(s, g, j) for j in range(0, len(g.order), max(1, len(g.order) // 4))]
        batch = X.concat([X.realise(s, X.Geometry(*(x[j:j + 1] for x in g)), TINY.values, bk)
                          for s, g, j in picked])
        traversal = X.KernelTraversal()
        res = traversal(batch, bk, TINY.ks)
        dec = traversal.declared
        assert len(picked) >= 15
        for i, (s, g, j) in enumerate(picked):
            case = X.case_of(s, g.entries[j], g.hits[j], int(g.order[j]), 0, TINY.values)
            runs = [("full", X._at(res.full, i, c, q), dict(algorithm="full", cull=cull, query=query))
                    for c, cull in enumerate(("none", "distance")) for q, query in enumerate(X.QUERIES)
                    if dec[c, q]]
            runs += [("restart", X._at(res.restart, i, ki, c, q),
                      dict(algorithm="restart", k=int(k), cull=cull, query=query))
                     for ki, k in enumerate(TINY.ks) for c, cull in enumerate(X.CULLS)
                     for q, query in enumerate(X.QUERIES) if dec[c, q]]
            assert len(runs) == 4 + 5 * len(TINY.ks)  # every variant a public function runs
            for which, got, kw in runs:
                want = harness.trace(case.bvh, case.origins, case.directions, record=bk.record, **kw)
                where = (s, j, kw)
                assert bits_of(got.t) == bits_of(want.t[0]) and got.prim == want.prim[0], where
                assert bits_of(got.u) == bits_of(want.u[0]) and bits_of(got.v) == bits_of(want.v[0]), where
                for f in ("steps", "restarts", "max_stack", "exhausted"):
                    assert getattr(got, f) == getattr(want.stats, f)[0], (where, f)
                assert got.n_leaves == want.n_leaves[0], where
                assert list(got.leaves) == list(want.leaves[0]), where
                if kw["query"] == "all":
                    assert got.n_hits == want.n_hits[0], where
    with pytest.raises(ValueError, match="width=5"):
        X.bucket_of(TINY, 5)


# ------------------------------------------------------------------------- planted faults

# in CI: mutants.PROVED_IN_CI, the single-sentinel flaw in test_a_counterexample_replays_as_a_repro_file
IN_CI = tuple(m for m in PROVED_IN_CI if m not in ("sentinel_read_as_last_child", "leaf_fold_one_row_past_count"))

# In CI each fault is hunted at the ci bounds' width 2 with the variants its smallest
# counterexample needs (every configuration and every k still, fewer programs to compile: each
# planted fault compiles its own); TRAIL_LONG=1 runs every fault at the whole ci bounds with
# every variant, as `trail prove` does.
NEEDS = {"sentinel_read_as_last_child": dict(culls=("none",), queries=("closest",)),
         "wrong_level_on_pop": dict(culls=("none",), queries=("closest",)),
         "strict_cull": dict(culls=("none", "distance"), queries=("closest",))}


@pytest.mark.parametrize("mutant", [m if m in IN_CI else pytest.param(m, marks=pytest.mark.long)
                                    for m in sorted(MUTANTS) if m != "leaf_fold_one_row_past_count"])
def test_every_planted_fault_is_found_at_the_ci_bounds(mutant):
    """`trail prove` at its default bounds finds every planted fault; the counterexample is
    the smallest failing configuration (nothing before it in the enumeration fails) and is
    within the tiny bounds. TRAIL_PROVE_REPORT=FILE appends each one (for the README table)."""
    long = bool(os.environ.get("TRAIL_LONG"))
    bounds = CI if long else CI_N2
    traversal = X.KernelTraversal(**({} if long else NEEDS[mutant]))
    with harness.compiled_as(mutant), MUTANTS[mutant]():
        table, found = X.prove(bounds, traversal=traversal)
    assert found, f"{mutant} survived {table.configurations} configurations"
    first = found[0]
    used = {int(v) for v in (*first.entries, *first.hits) if v < CI.values}
    assert len(used) <= TINY.values  # so the tiny bounds (84,859 configurations) find it too
    report = os.environ.get("TRAIL_PROVE_REPORT")
    if report:
        with open(report, "a") as f:
            f.write(json.dumps({"mutant": mutant, "configurations": table.configurations,
                                "theorems": [c.theorem for c in found],
                                "tree": X.describe_shape(first.shape), "width": len(first.shape),
                                "k": first.k, "cull": first.cull, "query": first.query,
                                "description": first.describe()}) + "\n")


def test_a_counterexample_replays_as_a_repro_file(tmp_path):
    """The smallest counterexample of the single-sentinel flaw, written as a repro file, fails
    `trail replay` while the flaw is planted and passes against the real traversal."""
    from fuzz import repro

    name = "sentinel_read_as_last_child"
    with harness.compiled_as(name), MUTANTS[name]():
        _, found = X.prove(CI_N2, traversal=X.KernelTraversal(**NEEDS[name]))
        path = X.write_repro(found[0], tmp_path / "sentinel.json", bounds=CI, found_with=name)
        ok_planted, report = repro.replay(path)
    assert not ok_planted, report
    used = {int(v) for v in (*found[0].entries, *found[0].hits) if v < CI.values}
    assert len(used) <= TINY.values  # a smallest counterexample, as for the other planted faults
    rec = repro.read(path)
    assert rec.property == X.REPLAYS[found[0].theorem] and rec.case.k == found[0].k
    ok_real, report = repro.replay(path)
    assert ok_real, report


def test_trail_prove_command(capsys):
    from trail import cli

    rc = cli.main(["prove", "--bounds", "tiny", "--limit", "3000"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "configurations" in out and "closest_hit" in out and "PROVED" in out


# A fault only the per-slot leaf fold has (the public functions' and the harness's one body):
# closest hits stay right, all-hits counts do not. The bounds need leaves of two triangles, so
# that a row past a leaf's count exists; the variants run are those the count is judged on.
FOLD = X.Bounds("fold", 2, 2, 1, 2, 2, 2, 1)


def test_a_fault_in_the_per_slot_leaf_fold_is_found():
    name = "leaf_fold_one_row_past_count"
    traversal = X.KernelTraversal(culls=("none",), queries=("closest", "all"))
    table, found = X.prove(FOLD, traversal=traversal)
    assert not found, [c.describe() for c in found]
    with harness.compiled_as(name), MUTANTS[name]():
        table, found = X.prove(FOLD, traversal=traversal)
    assert found, f"{name} survived {table.configurations} configurations"
    first = found[0]
    assert first.theorem == "fixed_interval", first.describe()  # F counts 3 hits, brute force 2
