"""Builders: the binned-SAH build (trail.build) and the shape-given builder (trail.topology)."""

from __future__ import annotations

import pathlib

import jax
import numpy as np
import pytest
import trimesh

import trail
from trail.build import (BinaryTree, binary_sah, build, build_from_triangles, check_depth,
                         collapse, round_outward, surface_area)
from trail.bvh import EMPTY, LEAF, MAX_LEAF, NODE, max_depth, validate
from trail.topology import depth, from_topology, node_count, slot_count, to_topology

ROOT = pathlib.Path(__file__).resolve().parents[1]
BUNNY = next((p for p in (ROOT / "trail" / "data" / "bunny.ply",
                          ROOT.parent / "shared" / "scenes" / "bunny.ply") if p.exists()), None)
WIDTHS = [2, 3, 4, 6, 8, 16]


@pytest.fixture(scope="module")
def bunny():
    if BUNNY is None:
        pytest.skip("bunny.ply is in neither trail/data/ nor ../shared/scenes/")
    mesh = trimesh.load(BUNNY, force="mesh")
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


@pytest.fixture(scope="module")
def bunny_bvhs(bunny):
    v, f = bunny
    return {w: build(v, f, w, check=False) for w in WIDTHS}  # each test validates its own


def leaf_slots(a):
    return np.argwhere(a["kind"] == LEAF)


def root_box(a):
    used = a["kind"][0] != EMPTY
    return a["lo"][0][used].min(axis=0), a["hi"][0][used].max(axis=0)


# ---------------------------------------------------------------------------------------------
# build


@pytest.mark.parametrize("width", WIDTHS)
def test_bunny_builds_valid_tree(bunny, bunny_bvhs, width):
    v, f = bunny
    bvh = bunny_bvhs[width]
    validate(bvh)
    a = bvh.to_numpy()
    assert bvh.width == width and a["kind"].shape[1] == width
    assert bvh.depth <= max_depth(width)
    assert a["lo"].dtype == np.float32 and a["tri"].dtype == np.float32
    # each face exactly once, stored as its float32-rounded vertices
    assert np.array_equal(np.sort(a["prim"]), np.arange(f.shape[0]))
    assert np.array_equal(a["tri"], v.astype(np.float32)[f[a["prim"]]])
    # leaves: 1 ... max_leaf triangles, boxes exactly tight (the vertices are float32 values)
    counts = a["count"][a["kind"] == LEAF]
    assert counts.min() >= 1 and counts.max() <= 4 and bvh.max_leaf <= 4
    for n, s in leaf_slots(a)[:500]:
        t = a["tri"][a["index"][n, s]:a["index"][n, s] + a["count"][n, s]].reshape(-1, 3)
        assert np.array_equal(a["lo"][n, s], t.min(axis=0))
        assert np.array_equal(a["hi"][n, s], t.max(axis=0))
    # interior nodes: children follow parents, every interior node has a used slot
    interior = np.argwhere(a["kind"] == NODE)
    assert (a["index"][interior[:, 0], interior[:, 1]] > interior[:, 0]).all()


@pytest.mark.parametrize("width", WIDTHS)
def test_bunny_sah_quality(bunny_bvhs, width):
    """SAH leaves are tiny next to the root: for the 16k-triangle bunny the mean leaf box has
    about 3e-4 of the root box's surface area (grouping consecutive faces in pairs gives 0.045)."""
    a = bunny_bvhs[width].to_numpy()
    leaf = a["kind"] == LEAF
    ratio = surface_area(a["lo"][leaf], a["hi"][leaf]).mean() / surface_area(*root_box(a))
    assert ratio < 2e-3
    # wide nodes are used: on average more than half the slots of a 4-wide node are filled
    if width == 4:
        assert (a["kind"] != EMPTY).sum(axis=1).mean() > 2.5


def test_build_is_deterministic(bunny):
    v, f = bunny
    one, two = build(v, f, 6).to_numpy(), build(v.copy(), f.copy(), 6).to_numpy()
    for key in one:
        assert np.array_equal(one[key], two[key]), key


@pytest.mark.parametrize("max_leaf", [1, 2, 8, 16])
def test_max_leaf_respected(bunny, max_leaf):
    v, f = bunny
    bvh = build(v, f, 4, max_leaf=max_leaf)
    counts = np.asarray(bvh.count)[np.asarray(bvh.kind) == LEAF]
    assert counts.max() <= max_leaf and bvh.max_leaf <= max_leaf
    assert counts.sum() == f.shape[0]


def test_float64_build(bunny):
    v, f = bunny
    with jax.enable_x64():  # a float64 BVH needs it (trail.bvh.on_device)
        bvh = build(v, f, 8, dtype=np.float64)
    assert np.asarray(bvh.lo).dtype == np.float64
    assert np.array_equal(np.asarray(bvh.tri), v[f[np.asarray(bvh.prim)]])


def test_build_from_triangles_and_small_meshes():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(300, 3, 3))
    bvh = build_from_triangles(tri, 3, max_leaf=2)
    a = bvh.to_numpy()
    assert np.array_equal(a["tri"], tri.astype(np.float32)[a["prim"]])
    one = build_from_triangles(tri[:1], 5)  # a single leaf: a root with one LEAF slot
    assert one.to_numpy()["kind"].tolist() == [[LEAF, EMPTY, EMPTY, EMPTY, EMPTY]]
    empty = build(np.zeros((0, 3)), np.zeros((0, 3), np.int32), 4)
    assert empty.num_triangles == 0 and (np.asarray(empty.kind) == EMPTY).all()
    # coincident triangles: no plane separates them, the build splits by position
    same = build_from_triangles(np.repeat(tri[:1], 100, axis=0), 4, max_leaf=3)
    counts = np.asarray(same.count)[np.asarray(same.kind) == LEAF]
    assert counts.sum() == 100 and counts.max() <= 3


def test_outward_rounding_bounds_float64_boxes():
    x = np.array([0.1, -0.1, 1 / 3, 1e30, -np.inf, np.inf])
    lo, hi = round_outward(x, x, np.float32)
    assert (lo.astype(np.float64) <= x).all() and (hi.astype(np.float64) >= x).all()
    assert (np.nextafter(lo, np.float32(np.inf)).astype(np.float64)[:4] > x[:4]).all()


def test_sah_separates_clusters():
    rng = np.random.default_rng(1)
    a = rng.random((40, 3, 3))
    b = rng.random((24, 3, 3)) + np.array([0.0, 0.0, 50.0])
    tri = np.concatenate([a, b])
    tree = binary_sah(tri.min(axis=1), tri.max(axis=1))
    left, right = tree.left[0], tree.right[0]
    groups = {tuple(sorted(tree.perm[tree.start[c]:tree.start[c] + tree.count[c]] >= 40))
              for c in (left, right)}
    assert groups == {(False,) * 40, (True,) * 24}


def chain_binary(n):
    """A binary tree of n interior nodes in a chain, each with a one-triangle leaf beside it."""
    ids = np.arange(2 * n + 1)
    left = np.full(ids.size, -1)
    right = np.full(ids.size, -1)
    left[:2 * n:2], right[:2 * n:2] = ids[1::2], ids[2::2]
    start = np.zeros(ids.size, np.int64)
    count = np.zeros(ids.size, np.int64)
    start[1::2] = np.arange(n)
    count[1::2] = 1
    start[-1], count[-1] = n, 1
    for i in range(2 * n - 2, -1, -2):
        start[i], count[i] = start[i + 1], count[i + 1] + count[i + 2]
    box = np.zeros((ids.size, 3))
    return BinaryTree(box, box + 1, left, right, start, count, np.arange(n + 1), n + 1)


def test_collapse_expands_the_largest_child_first():
    """Root 0 with interior children 1 (big box) and 2 (small box), each over two leaves."""
    lo = np.array([[0, 0, 0], [0, 0, 0], [20, 20, 20], [0, 0, 0], [5, 5, 5], [20, 20, 20],
                   [20.5, 20.5, 20.5]], np.float64)
    hi = np.array([[21, 21, 21], [10, 10, 10], [21, 21, 21], [5, 5, 5], [10, 10, 10],
                   [20.5, 20.5, 20.5], [21, 21, 21]], np.float64)
    binary = BinaryTree(lo, hi, np.array([1, 3, 5, -1, -1, -1, -1]),
                        np.array([2, 4, 6, -1, -1, -1, -1]), np.array([0, 0, 2, 0, 1, 2, 3]),
                        np.array([4, 2, 2, 1, 1, 1, 1]), np.arange(4), 3)
    three = collapse(binary, 3)
    # node 1 (larger) is replaced by its children 3, 4; node 2 stays interior
    assert three.kind.tolist() == [[LEAF, NODE, LEAF], [LEAF, LEAF, EMPTY]]
    assert three.index.tolist() == [[0, 1, 1], [2, 3, 0]]
    assert np.array_equal(three.lo[0, 1], lo[2]) and np.array_equal(three.hi[0, 2], hi[4])
    four = collapse(binary, 4)  # then node 2 too
    assert four.kind.tolist() == [[LEAF, LEAF, LEAF, LEAF]]
    assert four.index[0].tolist() == [0, 2, 1, 3] and four.depth == 1
    two = collapse(binary, 2)  # width 2 keeps the binary tree
    assert two.kind.shape == (3, 2) and two.depth == 2


def test_tree_helpers():
    tree = [[(0,), [(1, 2), None, None], None], None, (3,)]
    assert node_count(tree) == 3 and depth(tree) == 3 and slot_count(tree) == 5
    assert node_count([None, None]) == 1 and depth([None, None]) == 1


def test_collapse_of_a_chain():
    wide = collapse(chain_binary(30), 4)
    assert wide.depth == 10  # each 4-wide node takes 3 chain links
    assert (wide.kind == LEAF).sum() == 31


def test_too_deep_build_is_refused(monkeypatch):
    import sys

    module = sys.modules["trail.build"]
    monkeypatch.setattr(module, "binary_sah", lambda lo, hi, **kw: chain_binary(lo.shape[0] - 1))
    tri = np.random.default_rng(2).random((300, 3, 3))
    with pytest.raises(ValueError, match=r"depth 299 exceeds the limit max_depth\(2\)=256"):
        build_from_triangles(tri, 2)
    with pytest.raises(ValueError, match=r"depth 65 exceeds the limit max_depth\(16\)=64"):
        check_depth(65, 16)
    check_depth(64, 16)


V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float64)
F = np.array([[0, 1, 2], [0, 2, 3]], np.int64)

BUILD_ERRORS = [
    ("width-1", dict(width=1), r"width=1 is outside 2\.\.\.16"),
    ("width-17", dict(width=17), r"width=17 is outside 2\.\.\.16"),
    ("width-float", dict(width=4.0), r"width=4\.0 must be an integer"),
    ("width-bool", dict(width=True), r"width=True must be an integer"),
    ("max_leaf-0", dict(max_leaf=0), r"max_leaf=0 is outside 1\.\.\.16"),
    ("max_leaf-17", dict(max_leaf=17), r"max_leaf=17 is outside 1\.\.\.16"),
    ("bins-1", dict(bins=1), r"bins=1 is outside 2\.\.\."),
    ("dtype-int", dict(dtype=np.int32), r"dtype=int32 is not float32 or float64"),
    ("dtype-float16", dict(dtype=np.float16), r"dtype=float16 is not float32 or float64"),
    ("vertices-shape", dict(vertices=V[:, :2]), r"vertices must have shape \[V, 3\], got shape \(4, 2\)"),
    ("vertices-1d", dict(vertices=V.ravel()), r"vertices must have shape \[V, 3\]"),
    ("vertices-complex", dict(vertices=V + 0j), r"vertices must hold real numbers, got dtype=complex128"),
    ("vertices-nan", dict(vertices=np.where(V == 1, np.nan, V)), r"vertices\[1\]=.* is not finite"),
    ("vertices-overflow", dict(vertices=V * 1e300), r"vertices\[1\]=.* is not finite as float32"),
    ("faces-shape", dict(faces=F[:, :2]), r"faces must have shape \[F, 3\], got shape \(2, 2\)"),
    ("faces-float", dict(faces=F.astype(float)), r"faces must hold integers, got dtype=float64"),
    ("faces-high", dict(faces=F + 2), r"faces\[0, 2\]=4 is outside 0\.\.\.3 \(4 vertices\)"),
    ("faces-negative", dict(faces=F - 1), r"faces\[0, 0\]=-1 is outside 0\.\.\.3"),
]


@pytest.mark.parametrize("kw, message", [c[1:] for c in BUILD_ERRORS], ids=[c[0] for c in BUILD_ERRORS])
def test_build_errors(kw, message):
    kw = dict(kw)
    vertices, faces = kw.pop("vertices", V), kw.pop("faces", F)
    with pytest.raises(ValueError, match=message):
        build(vertices, faces, **kw)


@pytest.mark.parametrize("scale, message", [
    (1e-20, r"extent 1e-20 is below 1e-15"),
    (1e17, r"a coordinate of magnitude 1e\+17 exceeds 1e\+15"),
])
def test_build_refuses_scenes_float32_cannot_trace(scale, message):
    """Outside FLOAT32_RANGE the triangle test's products underflow (or overflow) and every ray
    misses: the build says so instead of returning a BVH that silently finds nothing."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64) * scale
    with pytest.raises(ValueError, match=message):
        trail.build(v, [[0, 1, 2]])


def test_scenes_at_the_ends_of_the_float32_range_are_traced():
    """Just inside FLOAT32_RANGE (extent 1e-15 near the origin; coordinates up to 1e15) a ray
    through the triangle's centroid hits it: the range is one where hits are found."""
    from trail.build import FLOAT32_RANGE

    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    for v in (tri * FLOAT32_RANGE[0], tri * FLOAT32_RANGE[1] / 2 + FLOAT32_RANGE[1] / 2):
        c = v.mean(axis=0)
        scale = float(np.ptp(v, axis=0).max())
        bvh = trail.build(v, [[0, 1, 2]], width=2)
        hit = trail.closest_hit(bvh, np.array([c - [0, 0, scale]], np.float32),
                                np.array([[0, 0, 1]], np.float32))
        assert int(hit.prim[0]) == 0, (scale, hit)


def test_build_from_triangles_shape_error():
    with pytest.raises(ValueError, match=r"triangles must have shape \[P, 3, 3\], got shape \(2, 9\)"):
        build_from_triangles(np.zeros((2, 9)), 4)


# ---------------------------------------------------------------------------------------------
# topology


def random_tree(rng, width, p, max_level=6):
    """A random tree over triangles 0 ... p-1: random shapes, empty slots, single children."""
    ids = list(rng.permutation(p))

    def node(level):
        slots = [None] * width
        used = rng.choice(width, size=rng.integers(1, width + 1), replace=False)
        for s in sorted(used):
            if ids and (level >= max_level or rng.random() < 0.6):
                k = int(rng.integers(1, min(len(ids), MAX_LEAF) + 1))
                slots[s] = tuple(int(i) for i in ids[:k])
                del ids[:k]
            elif ids:
                slots[s] = node(level + 1)
        if all(x is None for x in slots):
            slots[0] = (int(ids.pop()),) if ids else None
        return slots

    tree = node(0)
    while ids:  # place what is left in a chain down the first slot
        tree = [tuple(int(i) for i in ids[:MAX_LEAF])] + [tree] + [None] * (width - 2)
        del ids[:MAX_LEAF]
    return prune(tree)


def prune(node):
    """Drop interior nodes left without used slots (possible when triangles ran out)."""
    out = []
    for slot in node:
        if isinstance(slot, list):
            slot = prune(slot)
            slot = slot if any(x is not None for x in slot) else None
        out.append(slot)
    return out


def preorder_slots(a, node=0):
    for s in range(a["kind"].shape[1]):
        if a["kind"][node, s] != EMPTY:
            yield node, s
            if a["kind"][node, s] == NODE:
                yield from preorder_slots(a, int(a["index"][node, s]))


@pytest.mark.parametrize("seed", range(12))
def test_topology_round_trip(seed):
    rng = np.random.default_rng(seed)
    width = int(rng.integers(2, 17))
    p = int(rng.integers(1, 120))
    tree = random_tree(rng, width, p)
    tri = rng.normal(size=(p, 3, 3))
    bvh = from_topology(tree, tri)
    a = bvh.to_numpy()
    assert bvh.width == width and bvh.depth == depth(tree)
    assert bvh.num_nodes == node_count(tree)
    assert len(list(preorder_slots(a))) == slot_count(tree)
    assert a["lo"].dtype == np.float32  # dtype=None without jax_enable_x64
    # node rows in pre-order: the first interior child of the root is row 1
    first = next((s for s in tree if isinstance(s, list)), None)
    if first is not None:
        assert a["index"][0][a["kind"][0] == NODE][0] == 1
    back, back_tri = to_topology(bvh)
    assert back == tree
    assert np.array_equal(back_tri, tri.astype(np.float32))
    with jax.enable_x64():  # float64 triangles then give a float64 BVH
        wide = from_topology(tree, tri)
        assert np.asarray(wide.lo).dtype == np.float64
        assert np.array_equal(to_topology(wide)[1], tri)


@pytest.mark.parametrize("width", [2, 6, 16])
def test_build_round_trips_through_topology(bunny_bvhs, width):
    bvh = bunny_bvhs[width]
    tree, tri = to_topology(bvh)
    assert node_count(tree) == bvh.num_nodes and depth(tree) == bvh.depth
    again = from_topology(tree, tri)
    tree2, tri2 = to_topology(again)
    assert tree2 == tree and np.array_equal(tri2, tri)
    # tight boxes are the builder's boxes (both are exact), the root's included
    assert np.array_equal(np.asarray(again.lo)[0], np.asarray(bvh.lo)[0])
    assert np.array_equal(np.asarray(again.hi)[0], np.asarray(bvh.hi)[0])


def test_topology_float32_and_padding():
    tri = np.random.default_rng(3).normal(size=(5, 3, 3)).astype(np.float32)
    tree = [[(4,), None, [(0, 1)]], (2, 3), None]
    with pytest.raises(ValueError, match="node has 1 slots, expected width=3"):
        from_topology(tree, tri)
    tree = [[(4,), None, [(0, 1), None, None]], (2, 3), None]
    bvh = from_topology(tree, tri, pad_nodes=7, pad_triangles=9)
    a = bvh.to_numpy()
    assert a["lo"].dtype == np.float32
    assert a["kind"].shape == (7, 3) and (a["kind"][3:] == EMPTY).all()
    assert a["tri"].shape == (9, 3, 3) and (a["prim"][5:] == -1).all() and (a["tri"][5:] == 0).all()
    assert a["prim"][:5].tolist() == [4, 0, 1, 2, 3]  # leaf order is slot pre-order
    back, back_tri = to_topology(bvh)
    assert back == tree and np.array_equal(back_tri, tri) and back_tri.dtype == np.float32
    empty = from_topology([None, None], np.zeros((0, 3, 3)))
    assert empty.num_triangles == 0 and to_topology(empty)[0] == [None, None]


@pytest.mark.parametrize("width", [2, 3, 5, 16])
def test_chain_depth_limit(width):
    limit = max_depth(width)
    tri = np.random.default_rng(4).normal(size=(1, 3, 3))

    def chain(levels):
        tree = [(0,)] + [None] * (width - 1)
        for _ in range(levels - 1):
            tree = [None] * (width - 1) + [tree]
        return tree

    deepest = from_topology(chain(limit), tri)
    assert deepest.depth == limit
    with pytest.raises(ValueError, match=rf"depth {limit + 1} exceeds the limit max_depth\({width}\)={limit}"):
        from_topology(chain(limit + 1), tri)


def tight_and_grown(tree, tri, slack):
    return from_topology(tree, tri).to_numpy(), from_topology(tree, tri, slack=slack).to_numpy()


def test_float_slack_contains_tight_boxes():
    rng = np.random.default_rng(5)
    tree = random_tree(rng, 4, 60)
    tri = rng.normal(size=(60, 3, 3)).astype(np.float32)
    tight, grown = tight_and_grown(tree, tri, 0.25)
    used = tight["kind"] != EMPTY
    lo_t, hi_t = tight["lo"][used].astype(np.float64), tight["hi"][used].astype(np.float64)
    lo_g, hi_g = grown["lo"][used].astype(np.float64), grown["hi"][used].astype(np.float64)
    assert (lo_g <= lo_t - 0.25).all() and (hi_g >= hi_t + 0.25).all()
    # a parent grows by its own margin on top of its children's grown boxes
    for n, s in np.argwhere(tight["kind"] == NODE):
        c = tight["index"][n, s]
        kids = grown["kind"][c] != EMPTY
        assert (grown["lo"][n, s] <= grown["lo"][c][kids].min(axis=0) - 0.25 + 1e-6).all()
        assert (grown["hi"][n, s] >= grown["hi"][c][kids].max(axis=0) + 0.25 - 1e-6).all()
    assert np.array_equal(tight["kind"], grown["kind"])
    validate(from_topology(tree, tri, slack=0.25))


def test_array_slack_goes_to_its_slot_in_preorder():
    rng = np.random.default_rng(6)
    tree = [[(0,), [(1, 2), None, None], None], None, (3,)]
    tri = rng.normal(size=(4, 3, 3))
    s_n = slot_count(tree)
    assert s_n == 5
    tight = from_topology(tree, tri).to_numpy()
    order = list(preorder_slots(tight))
    assert order == [(0, 0), (1, 0), (1, 1), (2, 0), (0, 2)]
    for k in range(s_n):
        margin = np.zeros((s_n, 2, 3))
        margin[k, 0, 1] = 0.5  # grow lo.y of slot k only
        margin[k, 1, 2] = 2.0  # and hi.z
        grown = from_topology(tree, tri, slack=margin)
        validate(grown)
        g = grown.to_numpy()
        n, s = order[k]
        # the float64 margin, rounded outward to float32 by less than one step
        want_lo = np.float64(tight["lo"][n, s, 1]) - 0.5
        want_hi = np.float64(tight["hi"][n, s, 2]) + 2.0
        assert g["lo"][n, s, 1] <= want_lo < np.nextafter(g["lo"][n, s, 1], np.float32(np.inf))
        assert np.nextafter(g["hi"][n, s, 2], np.float32(-np.inf)) < want_hi <= g["hi"][n, s, 2]
        # slots above it grow with it (they must contain it); slots beside or below do not
        for j, (n2, s2) in enumerate(order):
            if (n2, s2) != (n, s) and not is_ancestor(order, j, k, tight):
                assert np.array_equal(g["lo"][n2, s2], tight["lo"][n2, s2]), (j, k)
                assert np.array_equal(g["hi"][n2, s2], tight["hi"][n2, s2]), (j, k)


def is_ancestor(order, j, k, a):
    """Whether used slot j (pre-order) is above used slot k."""
    n_k = order[k][0]
    n_j, s_j = order[j]
    while n_k != 0:
        parent = np.argwhere((a["kind"] == NODE) & (a["index"] == n_k))[0]
        if tuple(parent) == (n_j, s_j):
            return True
        n_k = parent[0]
    return False


TRI = np.random.default_rng(7).normal(size=(4, 3, 3))
_shared = [(0,), None]
_cyclic = [(0, 1, 2, 3), None]
_cyclic[1] = _cyclic

TOPOLOGY_ERRORS = [
    ("root-tuple", dict(tree=((0, 1, 2, 3), None)), r"tree must be a list of slots \(the root node\), got tuple"),
    ("root-none", dict(tree=None), r"tree must be a list of slots"),
    ("root-one-slot", dict(tree=[(0, 1, 2, 3)]), r"width=1 \(the root's slot count\) is outside 2\.\.\.16"),
    ("width-mismatch", dict(tree=[(0, 1, 2, 3), None], width=3), r"tree \(the root\) has 2 slots but width=3"),
    ("width-range", dict(tree=[(0, 1, 2, 3), None], width=17), r"width=17 is outside 2\.\.\.16"),
    ("slot-count", dict(tree=[[(0, 1), None, None], (2, 3)]), r"tree\[0\]: node has 3 slots, expected width=2"),
    ("empty-node", dict(tree=[[None, None], (0, 1, 2, 3)]), r"tree\[0\]: interior node has no used slot"),
    ("bad-slot-int", dict(tree=[(0, 1, 2), 3]), r"tree\[1\]: slot of type int; expected None, a list"),
    ("bad-slot-str", dict(tree=[(0, 1, 2, 3), "x"]), r"tree\[1\]: slot of type str"),
    ("bad-slot-deep", dict(tree=[[(0, 1), {2: 3}], (2, 3)]), r"tree\[0\]\[1\]: slot of type dict"),
    ("leaf-empty", dict(tree=[(), (0, 1, 2, 3)]), r"tree\[0\]: leaf holds 0 triangles, expected 1\.\.\.16"),
    ("leaf-17", dict(tree=[tuple(range(17)), None], triangles=np.zeros((17, 3, 3))), r"leaf holds 17 triangles"),
    ("leaf-float", dict(tree=[(0, 1.0), (2, 3)]), r"tree\[0\]: leaf entry 1\.0 is not a triangle index"),
    ("leaf-bool", dict(tree=[(0, True), (2, 3)]), r"leaf entry True is not a triangle index"),
    ("index-high", dict(tree=[(0, 1, 2), (4,)]), r"tree\[1\]: triangle index 4 is outside 0\.\.\.3 \(4 triangles\)"),
    ("index-negative", dict(tree=[(0, 1, 2), (-1,)]), r"triangle index -1 is outside"),
    ("duplicate", dict(tree=[(0, 1, 2), [(2, 3), None]]), r"triangle 2 is in two leaves: tree\[0\] and tree\[1\]\[0\]"),
    ("missing", dict(tree=[(0, 1), (3,)]), r"triangle 2 is in no leaf \(1 of 4 missing\)"),
    ("shared", dict(tree=[[_shared, _shared], (1, 2, 3)]), r"tree\[0\]\[1\]: this node list appears twice"),
    ("cyclic", dict(tree=_cyclic), r"tree\[1\]: this node list appears twice"),
    ("triangles-shape", dict(triangles=np.zeros((4, 9))), r"triangles must have shape \[P, 3, 3\], got shape \(4, 9\)"),
    ("triangles-nan", dict(triangles=np.where(np.arange(36).reshape(4, 3, 3) == 22, np.nan, TRI)),
     r"triangles\[2\]=.* is not finite as float32"),
    ("triangles-str", dict(triangles=np.full((4, 3, 3), "a")), r"triangles must hold real numbers"),
    ("dtype", dict(dtype=np.int64), r"dtype=int64 is not float32 or float64"),
    ("slack-negative", dict(slack=-0.1), r"slack=-0\.1 must be a finite number >= 0"),
    ("slack-nan", dict(slack=float("nan")), r"slack=nan must be a finite number >= 0"),
    ("slack-shape", dict(slack=np.zeros((3, 2, 3))), r"slack has shape \(3, 2, 3\), expected \(2, 2, 3\)"),
    ("slack-entry", dict(slack=np.array([[[0, 0, 0], [0, 0, 0]], [[0, -1, 0], [0, 0, 0]]])),
     r"slack\[1\]=.* must be finite and >= 0"),
    ("slack-type", dict(slack="big"), r"slack must be a number or an array of numbers"),
    ("pad-nodes", dict(pad_nodes=0), r"pad_nodes=0 is smaller than the 1 node rows the tree needs"),
    ("pad-triangles", dict(pad_triangles=3), r"pad_triangles=3 is smaller than the 4 triangle rows"),
    ("pad-float", dict(pad_nodes=2.0), r"pad_nodes=2\.0 must be an integer"),
]


@pytest.mark.parametrize("kw, message", [c[1:] for c in TOPOLOGY_ERRORS], ids=[c[0] for c in TOPOLOGY_ERRORS])
def test_topology_errors(kw, message):
    kw = dict(kw)
    tree = kw.pop("tree", [(0, 1), (2, 3)])
    triangles = kw.pop("triangles", TRI)
    with pytest.raises(ValueError, match=message):
        from_topology(tree, triangles, **kw)


def test_to_topology_needs_dense_prim_ids(bunny_bvhs):
    import dataclasses

    bvh = bunny_bvhs[4]
    shifted = dataclasses.replace(bvh, prim=np.asarray(bvh.prim) + 1)
    with pytest.raises(ValueError, match=r"prim ids in leaves must be 0\.\.\.16300 once each"):
        to_topology(shifted)


@pytest.mark.parametrize("width", [pytest.param(4, marks=pytest.mark.long), 8])
def test_restart_trail_equals_full_stack_equals_brute_force_on_each_builders_tree(width):
    # the Morton and PLOC trees padded to one layout (node and triangle rows, depth, max_leaf):
    # each traversal compiles once for both trees
    from properties import rays
    from tests.test_traversal import assert_same_hit
    from trail import scene
    from trail.bvh import next_bucket, pad

    v, f = scene.load(scene.scene_path("box"))
    built = {method: build(v, f, width, method=method) for method in ("morton", "ploc")}
    layout = dict(nodes=next_bucket(max(b.num_nodes for b in built.values())),
                  triangles=next_bucket(max(b.num_triangles for b in built.values())),
                  depth=max(b.depth for b in built.values()),
                  max_leaf=max(b.max_leaf for b in built.values()))
    o1, d1 = rays.camera_rays(v, 256, seed=1)
    o2, d2 = rays.random_rays(v, 256, seed=2)
    o, d = np.concatenate([o1, o2]), np.concatenate([d1, d2])
    for method, tree in built.items():
        bvh = pad(tree, **layout)
        ref = trail.closest_hit_full_stack(bvh, o, d)
        assert (np.asarray(ref.prim) >= 0).mean() > 0.3
        what = f"{method} tree, N={width}"
        assert_same_hit(ref, trail.closest_hit_brute_force(bvh, o, d), f"F vs brute force, {what}")
        for k in (0, 5):
            assert_same_hit(trail.closest_hit(bvh, o, d, stack_size=k), ref, f"R({k}) vs F, {what}")


@pytest.mark.parametrize("method, width", [("morton", w) for w in (2, 4, 8, 16)]
                         + [("ploc", w) for w in (2, 3, 4, 6, 8, 12, 16)])
def test_each_builders_bunny_bvh_is_valid(method, width):
    from trail import scene

    v, f = scene.load(scene.scene_path("bunny"))
    bvh = build(v, f, width, method=method, check=False)
    validate(bvh)
    a = bvh.to_numpy()
    assert np.array_equal(np.sort(a["prim"]), np.arange(f.shape[0]))
    assert np.array_equal(a["tri"], v.astype(np.float32)[f[a["prim"]]])
    counts = a["count"][a["kind"] == LEAF]
    assert counts.min() >= 1 and counts.max() <= 4
    assert bvh.depth <= max_depth(width)
