"""Deliberately wrong traversals: each plants one classic fault by replacing one kernel function.
The property suite must catch every one of them (tests/test_mutants.py). They live here, in the
tests, never in the library."""

from __future__ import annotations

import contextlib

import jax.numpy as jnp

from trail import intersect, order, restart_trail, short_stack, visit


@contextlib.contextmanager
def patched(module, name, replacement):
    original = getattr(module, name)
    setattr(module, name, replacement(original))
    try:
        yield
    finally:
        setattr(module, name, original)


def no_last_child_bit():
    """A popped entry never carries its last-child bit."""
    def make(orig):
        def peek(st):
            ref, _, dist = orig(st)
            return ref, jnp.asarray(False), dist
        return peek
    return patched(short_stack, "peek", make)


def wrong_level_on_pop():
    """The pop increments the counter one level too high (it searches from the grandparent)."""
    return patched(restart_trail, "pop", lambda orig: lambda trail, lay, below: orig(trail, lay, below - 1))


def overflow_drops_newest():
    """A push onto a full short stack discards the new entries instead of the oldest ones."""
    def make(orig):
        def push_many(st, n_push, entry, k, **kw):
            return orig(st, jnp.minimum(n_push, jnp.maximum(k - st.size, 0)), entry, k, **kw)
        return push_many
    return patched(short_stack, "push_many", make)


def strict_cull():
    """The cull test uses t_entry < bound instead of <=: children whose entry distance equals
    the (inflated) best hit are dropped."""
    def make(orig):
        def slab(ray, lo, hi, bound):
            t_entry, hit = orig(ray, lo, hi, bound)
            return t_entry, hit & (t_entry < bound)
        return slab
    return patched(intersect, "slab", make)


def no_slot_tiebreak():
    """Children are sorted by entry distance only: equal distances get equal ranks."""
    def make(orig):
        def ranks(t_entry, hit):
            rank = [sum(((tj < ti) & hj).astype(jnp.int32) for tj, hj in zip(t_entry, hit)) for ti in t_entry]
            return rank, sum(h.astype(jnp.int32) for h in hit)
        return ranks
    return patched(order, "ranks", make)


def empty_slot_hit_by_axis_rays():
    """An EMPTY slot counts as hit for rays with a zero direction component."""
    def make(orig):
        def visit_node(tab, ray, node, t_limit):
            v = orig(tab, ray, node, t_limit)
            axis = (ray.dir[0] == 0) | (ray.dir[1] == 0) | (ray.dir[2] == 0)
            extra = [(r == 0) & axis for r in v.refs]  # ref 0: an EMPTY slot
            hit = [h | x for h, x in zip(v.hit, extra)]
            t_entry = [jnp.where(x, jnp.zeros_like(t), t) for t, x in zip(v.t_entry, extra)]
            rank, m = order.ranks(t_entry, hit)
            return v._replace(t_entry=t_entry, hit=hit, rank=rank, m=m)
        return visit_node
    return patched(visit, "visit_node", make)


def sentinel_read_as_last_child():
    """The single-sentinel flaw: every counter at N-1 is read as 'the last child is in
    progress', also the one a pop has just incremented to N-1."""
    return patched(restart_trail, "deeper_zero", lambda orig: lambda trail, lay, level: jnp.asarray(False))


def leaf_fold_one_row_past_count():
    """The per-slot leaf fold tests one triangle row past the leaf's count (``j <= count``):
    the extra row is a real triangle (the next leaf's) or padding, so closest hits mostly stay
    right, but all-hits counts go wrong."""
    def make(orig):
        def leaf_candidate(tab, ray, ref, t_limit, max_leaf, intersector):
            first, count = visit.decode_leaf(ref)
            tris, prims = tab.triangles.block(first, max_leaf)
            hits = intersect.triangles(ray, tris, intersector)
            best = intersect.no_hit(ray.dtype, jnp.shape(ray.tmin))
            n = jnp.zeros(jnp.shape(ray.tmin), jnp.int32)
            for j, ((t, u, v), prim) in enumerate(zip(hits, prims)):
                ok = (j <= count) & (t <= t_limit) & (t < jnp.inf)
                best = intersect.merge(best, intersect.Best(jnp.where(ok, t, jnp.inf),
                                                            jnp.where(ok, prim, intersect.INT_MAX), u, v))
                n = n + ok.astype(jnp.int32)
            return best, n
        return leaf_candidate
    return patched(visit, "leaf_candidate", make)


MUTANTS = {
    "no_last_child_bit": no_last_child_bit,
    "wrong_level_on_pop": wrong_level_on_pop,
    "overflow_drops_newest": overflow_drops_newest,
    "strict_cull": strict_cull,
    "no_slot_tiebreak": no_slot_tiebreak,
    "empty_slot_hit_by_axis_rays": empty_slot_hit_by_axis_rays,
    "sentinel_read_as_last_child": sentinel_read_as_last_child,
    "leaf_fold_one_row_past_count": leaf_fold_one_row_past_count,
}

# Which hunt catches each fault of MUTANTS under CI=true (each once; TRAIL_LONG=1 runs both):
# these by the prover (tests/test_exhaustive.py; the single-sentinel flaw in its repro test, the
# leaf fold in its own test, at bounds with two triangles per leaf), the others by Hypothesis
# (tests/test_mutants.py). The prover's need N = 2 only.
PROVED_IN_CI = ("sentinel_read_as_last_child", "strict_cull", "wrong_level_on_pop",
                "leaf_fold_one_row_past_count")


# ---------------------------------------------------------------- a fault in another implementation

from properties import reference  # noqa: E402


def _flawed_first_left(orig):
    def first_left(trail, level, m, last):
        c = trail[level]
        return m - 1 if c == last else c  # every N-1 read as "the last child is in progress"
    return first_left


class ReferenceWithoutTheFix(reference.Reference):
    """properties.reference with the single-sentinel flaw put back: a counter at
    N-1 always means "the farthest child is in progress", also when a pop has just finished
    N-1 children and the ray has shrunk since (a leaf visited twice; the closest hit stays
    right). The planted fault of tests/test_reference.py, reachable as
    ``mutants:reference_without_the_fix``."""

    def trace(self, *args, **kw):
        with patched(reference, "first_left", _flawed_first_left):
            return super().trace(*args, **kw)


reference_without_the_fix = ReferenceWithoutTheFix()


# ---------------------------------------------------------------- the same fault in the C example

import pathlib  # noqa: E402
import tempfile  # noqa: E402

from properties import c_abi, harness  # noqa: E402

C_FIX = "int first = (c == last && deeper) ? m - 1 : c;"
C_FLAW = "int first = (c == last) ? m - 1 : c;  /* every N-1 read as in progress */"


def c_source_without_the_fix(folder) -> pathlib.Path:
    """properties/c_abi/short_stack.c with the single-sentinel flaw put back (the
    counter N-1 always read as "the farthest child is in progress"), written into ``folder``."""
    text = c_abi.SOURCE.read_text()
    assert text.count(C_FIX) == 1, f"{c_abi.SOURCE} no longer holds the fixed line {C_FIX!r}"
    path = pathlib.Path(folder) / "short_stack_without_the_fix.c"
    path.write_text(text.replace(C_FIX, C_FLAW))
    return path


class CTraversalWithoutTheFix(c_abi.CTraversal):
    """The C-ABI example compiled from :func:`c_source_without_the_fix`, reachable as
    ``mutants:CTraversalWithoutTheFix``."""

    def __init__(self):
        folder = tempfile.mkdtemp(prefix="trail-c-abi-mutant-")
        super().__init__(c_abi.build(folder, source=c_source_without_the_fix(folder)))


# ---------------------------------------------------------------- an intersector that over-promises

class CDeclaredWatertight(c_abi.CTraversal):
    """The C-ABI example (Moller-Trumbore) declaring itself watertight and exactly once:
    ``mutants:CDeclaredWatertight``. The theorems stated for those promises
    (rays_from_inside_hit, all_hits_parity, hard_cases_all_hits_parity,
    conformance_square_hits_once) must find a ray that slips through or is counted twice."""

    watertight = True
    exactly_once = True


class TrailMollerTrumboreDeclaredWatertight(harness.Trail):
    """Trail's own kernels with the Moller-Trumbore test, declaring the watertight test's
    promises anyway: ``mutants:TrailMollerTrumboreDeclaredWatertight``."""

    def __init__(self):
        super().__init__("moller-trumbore")
        self.watertight = self.exactly_once = True


# ---------------------------------------------------------------- a fault in the derivative rule

def derivative_wrong_vertex_order():
    """The derivative rule reads the hit triangle's vertices as (v0, v2, v1): the barycentric
    weights of v1 and v2 are swapped (and the normal flips, which t's own formula does not see).
    The hits are untouched; only derivatives with respect to vertices and those of u, v are
    wrong. The jitted Jacobian is compiled afresh inside the block and again after it."""
    from trail import derivatives

    def make(orig):
        def jacobian_one(o, d, tri, t, u, v, hit, barrier):
            return orig(o, d, tri[jnp.array([0, 2, 1])], t, u, v, hit, barrier)
        return jacobian_one

    @contextlib.contextmanager
    def planted():
        derivatives.jacobian.clear_cache()
        try:
            with patched(derivatives, "jacobian_one", make):
                yield
        finally:
            derivatives.jacobian.clear_cache()

    return planted()


DERIVATIVE_MUTANTS = {"derivative_wrong_vertex_order": derivative_wrong_vertex_order}


# ---------------------------------------------------------------- faults in the tie rule (issue 23)

def _tie_fault(tie):
    """intersect.inside_once with the sign of an exactly zero edge function taken from
    ``tie(E, ax, ay, bx, by, edge, facing)`` (edge: 0, 1, 2 for U, V, W; facing: +-1, the sign
    of det) instead of :func:`trail.intersect.edge_sign`."""
    def make(orig):
        def inside_once(U, V, W, x, y):
            A, B, C = 0, 1, 2
            facing = jnp.where(U + V + W < 0, -1, 1).astype(jnp.int8)
            signs = []
            for i, (E, a, b) in enumerate(((U, C, B), (V, A, C), (W, B, A))):
                ends = (x[a], y[a], x[b], y[b])
                signs.append(jnp.where(E == 0, tie(E, *ends, i, facing).astype(jnp.int8),
                                       intersect.edge_sign(E, *ends)))
            return (signs[0] == signs[1]) & (signs[1] == signs[2]) & (signs[0] != 0)
        return inside_once
    return patched(intersect, "inside_once", make)


def tie_flips_with_facing():
    """The tie rule read after normalising the winding: a back-facing triangle's edges are
    reversed for the inside test, but the tie is taken from the stored edge direction, so the
    two facings decide for opposite moved rays (a silhouette vertex or edge, where a front and
    a back triangle meet, is then claimed once instead of 0 or 2 times)."""
    return _tie_fault(lambda E, ax, ay, bx, by, edge, facing: intersect.edge_sign(E, ax, ay, bx, by) * facing)


def tie_flips_with_vertex_order():
    """A slip in one of the three edges: the tie of U (the edge opposite vertex A) is read on
    the reversed edge B -> C, so which edge of a triangle gets the wrong rule depends on the
    rotation of its vertices (two triangles sharing an edge may then both take or both drop it)."""
    return _tie_fault(lambda E, ax, ay, bx, by, edge, facing: jnp.where(
        edge == 0, intersect.edge_sign(E, bx, by, ax, ay), intersect.edge_sign(E, ax, ay, bx, by)))


def tie_ignores_edge_direction():
    """The tie taken on the edge's end points in a canonical order (lower y first, as one might
    to compute a shared edge the same way in both triangles) without flipping it back: both
    triangles of an edge get the same sign for it."""
    def tie(E, ax, ay, bx, by, edge, facing):
        swap = (ay > by) | ((ay == by) & (ax > bx))
        return intersect.edge_sign(E, jnp.where(swap, bx, ax), jnp.where(swap, by, ay),
                                   jnp.where(swap, ax, bx), jnp.where(swap, ay, by))
    return _tie_fault(tie)


def tie_counts_as_inside():
    """A zero edge function is compatible with either sign (the test before the tie rule): every
    triangle around a shared edge or vertex takes the ray (double hits)."""
    return patched(intersect, "inside_once", lambda orig: lambda U, V, W, x, y: intersect._inside(U, V, W))


def tie_counts_as_outside():
    """A zero edge function means outside: no triangle around a shared edge or vertex takes
    the ray (the cracks the watertight test exists to close)."""
    return _tie_fault(lambda E, ax, ay, bx, by, edge, facing: jnp.zeros_like(ax, jnp.int8))


def tie_reads_level_edge_as_rising():
    """The tie read from the sign of b_y - a_y alone, a zero difference read as positive (the
    edge "rising"): the rule's level-edge branch (a_y == b_y, decided by b_x - a_x) is lost. A zero
    direction component makes it common: with d_y = 0 the shear leaves y exact, and every edge
    in the origin's axis plane has both end points at sheared y = 0, hence a zero edge function;
    such an edge gets -1 in both directions, so the two triangles sharing it both drop a ray
    through it or both take it (issue 28)."""
    return _tie_fault(lambda E, ax, ay, bx, by, edge, facing: jnp.where(ay <= by, -1, 1).astype(jnp.int8))


TIE_MUTANTS = {
    "tie_flips_with_facing": tie_flips_with_facing,
    "tie_reads_level_edge_as_rising": tie_reads_level_edge_as_rising,
    "tie_flips_with_vertex_order": tie_flips_with_vertex_order,
    "tie_ignores_edge_direction": tie_ignores_edge_direction,
    "tie_counts_as_inside": tie_counts_as_inside,
    "tie_counts_as_outside": tie_counts_as_outside,
}
"""Planted faults of the watertight test's tie rule (issue 23): caught by tests/test_exactly_once.py
(fans through their vertex, closed meshes through every vertex and edge), not by the traversal
theorems of :data:`MUTANTS` (a fault in the triangle test is in every traversal and the brute
force alike)."""


# ---------------------------------------------------------------- a fault at zero direction components (issue 28)

def slab_reads_negative_zero_as_positive():
    """The slab test picks each axis's near and far planes by ``d < 0`` instead of the sign bit:
    a -0.0 direction component is read as positive while its reciprocal is -inf, so the near
    plane's distance (lo - o) * -inf is +inf for an origin inside the slab and every box is
    missed. Only rays with a -0.0 component see it: the generic cases' zeroed directions are
    +0.0, and the hard cases' axis rays (+-0) are judged for bit identity between traversals,
    which share the slab test; the direction classes' "signed-zero" and "axis" rays from inside
    must hit (properties.theorems.hard_cases_bit_identical)."""
    def make(orig):
        def slab(ray, lo, hi, bound):
            neg = [d < 0 for d in ray.dir]
            near = tuple(jnp.where(neg[a], hi[a], lo[a]) for a in range(3))
            far = [(jnp.where(neg[a], lo[a], hi[a]) - ray.org[a]) * ray.inv[a] for a in range(3)]
            far = [jnp.where(jnp.isnan(t), jnp.inf, t) for t in far]
            t_near = intersect._entry(ray, near)
            t_far = jnp.minimum(jnp.minimum(far[0], far[1]), far[2])
            t_far = t_far + intersect.rounded(jnp.abs(t_far) * (2 * intersect.gamma(3, t_far.dtype)), ray.zero)
            t_entry = jnp.maximum(t_near, ray.tmin)
            hit = (t_entry <= t_far) & (t_entry <= bound) & (t_far >= ray.tmin)
            return t_entry, hit
        return slab
    return patched(intersect, "slab", make)


DIRECTION_MUTANTS = {"slab_reads_negative_zero_as_positive": slab_reads_negative_zero_as_positive}
"""Planted faults at zero direction components (issue 28): caught by the hard cases' direction
classes (tests/test_cracks.py), not by the generic theorems of :data:`MUTANTS` (R(k) and F share
the slab test and miss alike)."""
