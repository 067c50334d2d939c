"""The theorems (R(k) against F, brute force and Embree) as plain functions of a generated :class:`~properties.strategies.Case`.

Each raises ``AssertionError`` with the ray, the traversals and both answers when it fails,
and returns the numbers a campaign reports (for coverage tables). Preconditions are in each
docstring; a property that needs one checks it and returns without judging (counted as
``skipped`` in :func:`properties.runner`), never silently weakens its claim.

Every theorem takes ``impl``, the implementation it checks (a :class:`properties.Traversal`,
see :mod:`properties.protocol`); the default, None, is trail's own kernels
(:data:`properties.harness.TRAIL`, through :mod:`properties.harness`: the same kernels as the
public functions, with N and k traced so one compile serves all of them), judged bit for bit
exactly as before the protocol existed. For any implementation each theorem is stated against
its own full-stack mode (k = None); comparisons with trail's brute force and with Embree follow
its declared ``compare`` ("bitwise", or "prim" within ``t_tolerance``).
"""

from __future__ import annotations

import numpy as np

from properties import harness, protocol
from properties import reported as P
from trail.build import FLOAT32_RANGE
from properties.harness import RECORD

from .strategies import Case

CULLS = ("none", "distance", "parent")


def _padded(case):
    """The case's BVH in the harness's size class (made once, shared by every traversal)."""
    cache = protocol.arrays_of(case).cache
    if cache.get("padded") is None:
        cache["padded"] = harness.bucket(case.bvh)
    return cache["padded"]


def _run(case: Case, algorithm: str, **kw) -> harness.Result:
    if "padded" not in kw:
        kw["padded"] = _padded(case)
    return harness.trace(case.bvh, case.origins, case.directions, algorithm=algorithm,
                         width=case.width, tmin=case.tmin, tmax=case.tmax, **kw)


def _impl(impl):
    return harness.TRAIL if impl is None else impl


def _trace(case, impl, *, k=None, cull: str = "none", query: str = "closest") -> harness.Result:
    """``impl`` on the case's BVH and rays: R(k) for an int k, its full-stack mode for None."""
    return protocol.run(_impl(impl), protocol.arrays_of(case), protocol.rays_of(case), k=k,
                        cull=cull, query=query)


def _name(impl, k=None, cull="none", query="closest") -> str:
    """How messages name a traversal: R(k)/F/F+cull, with the implementation's class for others."""
    base = "F" if k is None else f"R({k}"
    if k is None:
        base += "+cull" if cull == "distance" else ""
    else:
        base += f", cull={cull})"
    if query != "closest":
        base = f"{query}-hit{'s' if query == 'all' else ''} {base}"
    return base if impl is None or impl is harness.TRAIL else f"{type(impl).__name__} {base}"


def _culls(impl) -> tuple:
    return CULLS if impl is None else tuple(c for c in CULLS if c in protocol.culls_of(impl))


def _seq(r, i) -> tuple:
    return tuple(r.leaves[i, : r.n_leaves[i]].tolist())


def _recorded(r, i) -> bool:
    """Whether ray i's visit record did not overflow (trail's holds RECORD leaves)."""
    return r.n_leaves[i] <= r.leaves.shape[1]


def _short_of_full(r, i) -> bool:
    """Whether ray i's record holds fewer leaves than it can (surely complete)."""
    return r.n_leaves[i] < r.leaves.shape[1]


def _assert_same(case: Case, a, b, name_a: str, name_b: str):
    """(t, prim, u, v) the same values (u, v where both report them, :mod:`properties.reported`);
    NaN equals NaN."""
    differ = P.hit_fields_differ(P.runs_of(a), P.runs_of(b), bits=False)
    for f, bad in differ.items():
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise AssertionError(
                f"{name_a} and {name_b} disagree on ray {i} ({case.ray_kinds[i]}): "
                f"{name_a}: t={a.t[i]!r} prim={a.prim[i]}{_uv(a, i)}; "
                f"{name_b}: t={b.t[i]!r} prim={b.prim[i]}{_uv(b, i)} "
                f"(field {f})\n{case.describe()}")


def _uv(r, i) -> str:
    return "" if r.u is None or r.v is None else f" u={r.u[i]!r} v={r.v[i]!r}"


def _assert_none(bad, case: Case, what) -> None:
    """Fail naming the first ray where ``bad`` holds: ``what(i)`` says what went wrong there."""
    bad = np.asarray(bad)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise AssertionError(f"ray {i} ({case.ray_kinds[i]}): {what(i)}\n{case.describe()}")


def closest_hit_bit_identical(case: Case, impl=None):
    """Theorem 1. R(k) for every culling variant, F, F+cull and brute force return the same
    (t, prim, u, v) bit for bit, ties in t going to the smaller primitive id.

    For an implementation (``impl``): its R(k) for every culling variant it declares and its
    F+cull (if it declares "distance") return its F's t and prim (u, v when reported) bit for
    bit, and never give up; its F agrees with trail's brute force as it declares: bit for bit
    ("bitwise", exactly the claim above) or by primitive away from ties within its
    t_tolerance ("prim", see :func:`_agree_with_brute`).

    Optional fields (:data:`properties.reported.WHEN_MISSING`): u, v are compared where both
    traversals report them; giving up is judged where ``exhausted`` is reported.

    Preconditions: none (any valid BVH, any ray; invalid rays must miss in all of them)."""
    ref = _run(case, "brute")
    full = _trace(case, impl)
    mode, tol = protocol.compare_of(_impl(impl))
    if mode == "bitwise":
        _assert_same(case, full, ref, _name(impl), "brute force")
    else:
        _agree_with_brute(case, full, ref, tol, _name(impl))
    culls = _culls(impl)
    if "distance" in culls:
        _assert_same(case, _trace(case, impl, cull="distance"), ref if mode == "bitwise" else full,
                     _name(impl, cull="distance"), "brute force" if mode == "bitwise" else _name(impl))
    for cull in culls:
        r = _trace(case, impl, k=case.k, cull=cull)
        _assert_same(case, r, ref if mode == "bitwise" else full, _name(impl, case.k, cull),
                     "brute force" if mode == "bitwise" else _name(impl))
        _assert_none(P.gave_up(P.runs_of(r)), case, lambda i: f"{_name(impl, case.k, cull)} hit its iteration cap")
    return {"hits": int((ref.prim >= 0).sum())}


def _leaf_sequences(r: harness.Result):
    return [_seq(r, i) for i in range(len(r.t))]


def no_leaf_twice_and_visit_sets(case: Case, impl=None):
    """Theorem 2 (closest-hit queries). For every ray whose visit record did not overflow:

    - R(k) tests no leaf twice, for every culling variant;
    - leaves(F+cull) ⊆ leaves(R(k)) ⊆ leaves(F) for cull="none", and R(k)'s leaf order is a
      subsequence of F's;
    - with cull="distance", leaves(R(k)) ⊇ leaves(F+cull).

    For an implementation: the same relations between its own R(k), F and F+cull, for the
    culling variants it declares (without "distance", leaves(F) takes F+cull's place: the
    relations R(k) ⊆ F and "no leaf twice" still bind).

    Preconditions: a valid BVH (boxes bound their contents; nesting and tightness are NOT
    assumed). Which relations hold without nesting is exactly what this property tests."""
    fr = _trace(case, impl)
    f = _leaf_sequences(fr)
    culls = _culls(impl)
    fcr = _trace(case, impl, cull="distance") if "distance" in culls else None
    fc = _leaf_sequences(fcr) if fcr is not None else None
    judged = 0
    for cull in culls:
        r = _trace(case, impl, k=case.k, cull=cull)
        rs = _leaf_sequences(r)
        for i, seq in enumerate(rs):
            if not _recorded(r, i) or not _short_of_full(fr, i) or (fcr is not None and not _recorded(fcr, i)):
                continue
            judged += 1
            where = f"ray {i} ({case.ray_kinds[i]}), {_name(impl, case.k, cull)}"
            assert len(set(seq)) == len(seq), f"{where} visits a leaf twice: {seq}\n{case.describe()}"
            if fc is not None:
                assert set(fc[i]) <= set(seq), (f"{where} skips leaves F+cull visits: F+cull {fc[i]}, "
                                                f"R {seq}\n{case.describe()}")
            if cull == "none":
                pos = {leaf: j for j, leaf in enumerate(f[i])}
                assert set(seq) <= set(f[i]), (f"{where} visits leaves F does not: F {f[i]}, R {seq}"
                                               f"\n{case.describe()}")
                idx = [pos[x] for x in seq]
                assert idx == sorted(idx), (f"{where}: leaf order is not a subsequence of F's: "
                                            f"F {f[i]}, R {seq}\n{case.describe()}")
    return {"judged": judged}


def fixed_interval_same_visits(case: Case, impl=None):
    """Theorem 2 (fixed interval). For all-hits queries (nothing shrinks the interval) R(k)
    visits exactly F's leaves in F's order and counts the same hits, and (trail's own
    traversals) F counts brute force's number of triangles hit; any-hit queries return the
    same hit as F.

    For an implementation: its own R(k) against its own F, for the queries it declares (hit
    counts, and any-hit occlusion against the all-hits count, where ``n_hits`` is reported; u,
    v where both report them).

    Preconditions: none beyond a valid BVH; judged on rays whose record did not overflow; an
    implementation that declares neither "all" nor "any" is not judged."""
    queries = protocol.queries_of(_impl(impl))
    if "all" not in queries and "any" not in queries:
        return {"judged": 0, "skipped": "no fixed-interval query declared"}
    f = None
    if "all" in queries:
        f = _trace(case, impl, query="all")
        r = _trace(case, impl, k=case.k, query="all")
        _assert_none(P.count_differs(P.runs_of(r), P.runs_of(f)), case,
                     lambda i: f"{_name(impl, case.k, query='all')} counts {r.n_hits[i]} hits, F {f.n_hits[i]}")
        own = _impl(impl)
        if isinstance(own, harness.Trail):  # trail's own: F's count is brute force's
            b = _run(case, "brute", intersector=own.intersector)
            bad = f.n_hits != b.n_hits
            assert not bad.any(), (
                f"ray {int(np.flatnonzero(bad)[0])}: all-hits F counts {f.n_hits[bad][0]} hits, "
                f"brute force {b.n_hits[bad][0]} triangles hit\n{case.describe()}")
        for i in range(len(f.t)):
            if _recorded(f, i):
                assert _recorded(r, i) and _seq(r, i) == _seq(f, i), (
                    f"ray {i} ({case.ray_kinds[i]}): {_name(impl, case.k, query='all')} visits "
                    f"{list(_seq(r, i))}, F visits "
                    f"{list(_seq(f, i))}\n{case.describe()}")
    if "any" in queries:
        fa = _trace(case, impl, query="any")
        ra = _trace(case, impl, k=case.k, query="any")
        _assert_same(case, ra, fa, f"any-hit R({case.k})", "any-hit F")
        if f is not None:
            _assert_none(P.occlusion_differs(P.runs_of(ra), P.runs_of(f)), case,
                         lambda i: f"any-hit R({case.k}) prim {ra.prim[i]} but all-hits F counts "
                                   f"{f.n_hits[i]} hits (occlusion)")
    return {}


def enough_stack_means_no_restart(case: Case, impl=None):
    """Theorem 2 (no overflow). With k at least F's deepest stack use on a ray, R(k) never
    restarts on that ray and matches F step for step (same steps, same leaves, same order);
    with cull="distance" it matches F+cull the same way.

    For an implementation: against its own F (F+cull for "distance", if declared); restarts
    and steps are judged where it reports them, leaves always (:mod:`properties.reported`).

    Precondition: judged per ray, only where k >= F's max stack use on it (for F+cull, k >=
    F+cull's max stack use; for an implementation that does not report its stack use, k >= the
    full stack's size, depth * (N - 1): :func:`properties.reported.stack_use`)."""
    judged = 0
    refs = [("none", _trace(case, impl))]
    if "distance" in _culls(impl):
        refs.append(("distance", _trace(case, impl, cull="distance")))
    full_size = protocol.arrays_of(case).full_stack_size
    for cull, ref in refs:
        r = _trace(case, impl, k=case.k, cull=cull)
        rr, fr = P.runs_of(r), P.runs_of(ref)
        ok = P.stack_use(fr, full_size) <= case.k
        judged += int(ok.sum())

        def where(i):
            stack = "?" if ref.stats.max_stack is None else ref.stats.max_stack[i]
            return f"{_name(impl, case.k, cull)}, F max stack {stack} (full stack {full_size})"

        _assert_none(ok & P.restarted(rr), case, lambda i: f"{where(i)}: {r.stats.restarts[i]} restarts")
        _assert_none(ok & P.steps_differ(rr, fr), case,
                     lambda i: f"{where(i)}: {r.stats.steps[i]} steps vs {ref.stats.steps[i]}")
        _assert_none(ok & P.record_differs(rr, fr), case,
                     lambda i: f"{where(i)}: leaves {list(_seq(r, i))} vs {list(_seq(ref, i))}")
    return {"judged": judged}


def terminates_within_bound(case: Case, impl=None):
    """Theorem 4. R(k) ends on every ray (never reaches its iteration cap), with
    steps(R(k)) <= steps(F) + restarts * depth and restarts <= steps(F) (each restart follows
    the pop of a finished reference and re-descends at most depth levels), and its
    per-ray state stays within the design: at most k stack entries, never more than F's; no
    more leaf visits than every leaf once per descent.

    For an implementation: it returns (for every culling variant it declares), and each bound
    is judged on what it reports (exhausted, max_stack, steps, restarts; the leaves it visited
    are at most every leaf once per descent, once in all where it does not report restarts:
    :mod:`properties.reported`).

    Preconditions: none."""
    f = _trace(case, impl)
    fr = P.runs_of(f)
    depth = case.bvh.depth
    leaves = int((protocol.arrays_of(case).kind == protocol.LEAF).sum())
    for cull in _culls(impl):
        r = _trace(case, impl, k=case.k, cull=cull)
        rr, s = P.runs_of(r), r.stats
        where = _name(impl, case.k, cull)
        _assert_none(P.gave_up(rr), case, lambda i: f"{where} did not terminate")
        _assert_none(P.over_k(rr, case.k), case, lambda i: f"{where} held {s.max_stack[i]} > k entries")
        if cull == "none":
            _assert_none(P.over_full(rr, fr), case,
                         lambda i: f"{where} held more entries than F: {s.max_stack[i]} > {f.stats.max_stack[i]}")
        _assert_none(P.leaves_over_bound(rr, leaves), case,
                     lambda i: f"{where} visited {r.n_leaves[i]} leaves, more than every one of the "
                               f"{leaves} once per descent (restarts: "
                               f"{'?' if s.restarts is None else s.restarts[i]})")
        _assert_none(P.restarts_over_steps(rr, fr), case,
                     lambda i: f"{where} restarts {s.restarts[i]} times, more than F's {f.stats.steps[i]} steps")
        parent = cull == "parent"  # the parent variant re-intersects parents
        _assert_none(P.steps_over_bound(rr, fr, depth, parent), case,
                     lambda i: f"{where} took {s.steps[i]} steps, bound "
                               f"{P.step_bound(rr, fr, depth, parent)[i]}")
    return {}


THEOREMS = {
    "closest_hit_bit_identical": closest_hit_bit_identical,
    "no_leaf_twice_and_visit_sets": no_leaf_twice_and_visit_sets,
    "fixed_interval_same_visits": fixed_interval_same_visits,
    "enough_stack_means_no_restart": enough_stack_means_no_restart,
    "terminates_within_bound": terminates_within_bound,
}


# ---- Theorem 3: Embree ---------------------------------------------------------------------

T_TOLERANCE = 1e-5  # relative |t_trail - t_embree| / t accepted as the same hit distance
GRAZE = 1e-5  # a float64 barycentric this close to 0 is an edge/vertex graze


def _f64_hit(o, d, tri):
    """Float64 Moller-Trumbore of one ray against one triangle: (t, u, v) with no interval
    check (inf when parallel)."""
    v0, v1, v2 = (np.asarray(x, np.float64) for x in tri)
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    e1, e2 = v1 - v0, v2 - v0
    p = np.cross(d, e2)
    det = e1 @ p
    if det == 0:
        return np.inf, np.nan, np.nan
    s = o - v0
    u = (s @ p) / det
    q = np.cross(s, e1)
    return (e2 @ q) / det, u, (d @ q) / det


def t_error_bound(o, d, tri, t64, *, tolerance: float = T_TOLERANCE) -> float:
    """How far a float32 t of the ray's crossing with ``tri``'s plane may be from the float64
    one: T_TOLERANCE relative, or 8 float32 epsilons of the largest origin-relative vertex
    coordinate, over the direction's component along the normal (what rounding the differences
    v - o alone moves the plane by), whichever is larger. For hits at moderate distances this
    is tighter than T_TOLERANCE; it grows only when the origin is near a large triangle."""
    v = np.asarray(tri, np.float64) - np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    n = np.cross(v[1] - v[0], v[2] - v[0])
    cos = abs(n @ d) / max(np.linalg.norm(n), 1e-300)
    eps = np.finfo(np.float32).eps / 2
    return max(tolerance * abs(t64), 8 * eps * float(np.abs(v).max()) / max(cos, 1e-300))


def near_edge(o, d, tri, t64) -> bool:
    """Whether the float64 hit point of the ray on ``tri``'s plane (at ``t64``) lies within
    float32 rounding of one of its edge lines: 16 float32 epsilons of the largest
    origin-relative vertex coordinate, in world units. For slivers and tiny triangles a
    barycentric threshold says nothing; this distance says whether float32 arithmetic (which
    rounds v - o) can put the ray on either side of the edge."""
    if not np.isfinite(t64):
        return False
    v = np.asarray(tri, np.float64) - np.asarray(o, np.float64)
    p = np.asarray(d, np.float64) * t64
    eps = np.finfo(np.float32).eps / 2
    scale = 16 * eps * float(np.abs(v).max())
    for a, b in ((v[0], v[1]), (v[1], v[2]), (v[2], v[0])):
        e = b - a
        ln = float(np.linalg.norm(e))
        dist = float(np.linalg.norm(p - a)) if ln == 0 else float(np.linalg.norm(np.cross(e, p - a))) / ln
        if dist <= scale:
            return True
    return False


def classify(o, d, tri_of, a_t, a_prim, b_t, b_prim, *, tolerance: float = T_TOLERANCE,
             interval=None, edges: bool = False):
    """Classify a disagreement between two closest hits (a: trail, b: Embree) on one ray:
    "agree" (the same primitive, t within ``tolerance`` (default T_TOLERANCE) of Embree's or
    within :func:`t_error_bound` of float64's), "tie" (different primitives within
    ``tolerance`` of the same t), "graze" (a hit within GRAZE of an edge or vertex in float64;
    with ``edges``, also one within float32 rounding of an edge line, :func:`near_edge`, and
    then also the same primitive at different t: on a sliver the plane itself is ill-defined),
    "boundary" (with ``interval`` = (tmin, tmax): a hit whose float64 t is within
    :func:`t_error_bound` of an end of the interval), or "mismatch"."""
    if a_prim == b_prim:
        if a_prim < 0 or abs(a_t - b_t) <= tolerance * max(abs(b_t), 1e-30):
            return "agree"
        # a hit close to the origin next to a large triangle: t itself is ill-conditioned in
        # float32 (both answers may be far from float64's); agree when trail's t is within the
        # error float32 differences v - o allow (:func:`t_error_bound`) of the float64 t
        t64 = _f64_hit(o, d, tri_of(a_prim))[0]
        if abs(a_t - t64) <= t_error_bound(o, d, tri_of(a_prim), t64, tolerance=tolerance):
            return "agree"
        if edges and near_edge(o, d, tri_of(a_prim), t64):  # a sliver's plane is ill-defined
            return "graze"
        return "mismatch"
    hits = [(t, p) for t, p in ((a_t, a_prim), (b_t, b_prim)) if p >= 0]
    for _, p in hits:
        t64, u, v = _f64_hit(o, d, tri_of(p))
        if min(u, v, 1 - u - v) < GRAZE or (edges and near_edge(o, d, tri_of(p), t64)):
            return "graze"
    if interval is not None:
        for _, p in hits:
            t64 = _f64_hit(o, d, tri_of(p))[0]
            bound = t_error_bound(o, d, tri_of(p), t64, tolerance=tolerance)
            if any(abs(t64 - float(end)) <= bound for end in interval if np.isfinite(end)):
                return "boundary"
    if len(hits) == 2:  # both hit: a tie when the two triangles are hit at the same float64 t
        ta = _f64_hit(o, d, tri_of(a_prim))[0]
        tb = _f64_hit(o, d, tri_of(b_prim))[0]
        if abs(ta - tb) <= tolerance * max(abs(ta), abs(tb), 1e-30):
            return "tie"
    return "mismatch"




def _in_float32_range(case) -> bool:
    """Whether the case's triangles (extent and magnitude) and finite origins lie where trail's
    float32 products neither underflow nor overflow (:data:`FLOAT32_RANGE`)."""
    tri = np.asarray(protocol.arrays_of(case).tri, np.float64)
    tri = tri[np.asarray(protocol.arrays_of(case).prim) >= 0].reshape(-1, 3)
    if not len(tri):
        return True
    o = np.asarray(protocol.rays_of(case).origins, np.float64)
    o = o[np.isfinite(o).all(axis=1)]
    big = max(float(np.abs(tri).max()), float(np.abs(o).max()) if len(o) else 0.0)
    return float(np.ptp(tri, axis=0).max()) >= FLOAT32_RANGE[0] and big <= FLOAT32_RANGE[1]


def _agree_with_brute(case, got, ref, tolerance: float, name: str):
    """An implementation with arithmetic of its own ("prim") against trail's brute force: on
    every ray where the two answers differ, :func:`classify` (with the interval's ends and
    float32 edge grazes) must not say "mismatch". Judged only on cases inside
    :data:`FLOAT32_RANGE` (beyond it trail's float32 answer is not the reference: at scale
    1e-30 its products underflow and every hit is lost)."""
    if not _in_float32_range(case):
        return
    a = protocol.arrays_of(case)
    rays = protocol.rays_of(case)
    rows = np.flatnonzero(a.prim >= 0)
    row_of = dict(zip(a.prim[rows].tolist(), rows.tolist()))

    def tri_of(p):
        return a.tri[row_of[int(p)]]

    differ = (got.prim != ref.prim) | ~((got.t == ref.t) | (np.isnan(got.t) & np.isnan(ref.t)))
    for i in np.flatnonzero(differ):
        c = classify(rays.origins[i], rays.directions[i], tri_of, float(got.t[i]), int(got.prim[i]),
                     float(ref.t[i]), int(ref.prim[i]), tolerance=tolerance,
                     interval=(rays.tmin[i], rays.tmax[i]), edges=True)
        assert c != "mismatch", (f"{name} and brute force disagree on ray {i} ({case.ray_kinds[i]}): "
                                 f"{name}: t={got.t[i]!r} prim={got.prim[i]}; brute force: "
                                 f"t={ref.t[i]!r} prim={ref.prim[i]} (not a tie, graze or interval end;"
                                 f" t tolerance {tolerance})\n{case.describe()}")


_EMBREE: dict = {}


def agrees_with_embree(case, impl=None):
    """Theorem 3. On a real mesh, trail's closest hit (R(k), the BVH the builder makes) and
    Embree's (robust mode) agree on the primitive, and on t within T_TOLERANCE relative, except
    on rays whose answer is ambiguous; every disagreement is classified (see :func:`classify`)
    and a "mismatch" fails.

    For an implementation: its R(k) on the same BVH, t within its t_tolerance if it declares
    "prim" (T_TOLERANCE otherwise).

    Preconditions: valid rays (finite, non-zero direction) against an embedded mesh."""
    from properties.oracle import Embree

    if case.mesh not in _EMBREE:
        _EMBREE[case.mesh] = Embree(case.vertices, case.faces)
    ref = _EMBREE[case.mesh].closest_hit(case.origins, case.directions)
    if impl is None:
        got = harness.trace(case.bvh, case.origins, case.directions, algorithm="restart",
                            width=case.width, k=case.k, padded=case.padded)
    else:
        got = _trace(case, impl, k=case.k)
    mode, tol = protocol.compare_of(_impl(impl))
    tol = tol if mode == "prim" else T_TOLERANCE
    v32 = case.vertices.astype(np.float32)

    def tri_of(p):
        return v32[case.faces[p]]

    kinds = {}
    for i in range(len(got.t)):
        c = classify(case.origins[i], case.directions[i], tri_of, float(got.t[i]), int(got.prim[i]),
                     float(ref.t[i]), int(ref.prim[i]), tolerance=tol)
        kinds[c] = kinds.get(c, 0) + 1
        assert c != "mismatch", (f"ray {i}: {'trail' if impl is None else type(impl).__name__} "
                                 f"R({case.k}) t={got.t[i]!r} prim={got.prim[i]}, "
                                 f"Embree t={ref.t[i]!r} prim={ref.prim[i]}\n{case.describe()}")
    return kinds


MESH_THEOREMS = {"agrees_with_embree": agrees_with_embree}


INSIDE_KINDS = ("random", "vertex", "edge",  # the rays of properties.hard_cases.inside_rays
                "dir-zero", "dir-signed-zero", "dir-denormal", "dir-tiny", "dir-axis")  # direction_rays


def hard_cases_bit_identical(case, *, intersector: str = "watertight", impl=None):
    """Theorem 1 on the hard cases (issue 5), plus watertightness. On a closed embedded mesh in
    a hard placement (offset 1e5, scale 1e-6 or 1e6, float32 vertices) with hard rays (from
    inside at vertices and edge midpoints, axis-parallel, at axis-aligned faces, from the
    surface, NaN/inf): R(k) with the drawn culling variant, F and F+cull return the same
    (t, prim, u, v) bits; and every ray from inside hits (watertight test).

    For an implementation: its own R(k) (the drawn variant if it declares it, else "none"),
    F and F+cull (if declared), bit for bit on what it reports; the inside rays must hit only
    if it declares ``watertight = True`` (:func:`properties.protocol.intersector_of`).

    Preconditions: the mesh is closed and each inside ray starts at a point of winding number
    1 (what :func:`properties.hard_cases.inside_rays` guarantees); nothing for the bit identity."""
    from . import hard_cases as hc

    r = case.rays
    if impl is None:
        args = dict(padded=case.padded, width=case.width, tmin=r.tmin.astype(np.float32),
                    tmax=r.tmax.astype(np.float32), intersector=intersector)
        o, d = r.origins.astype(np.float32), r.directions.astype(np.float32)
        got = harness.trace(case.bvh, o, d, algorithm="restart", k=case.k, cull=case.cull, **args)
        full = harness.trace(case.bvh, o, d, algorithm="full", **args)
        fcull = harness.trace(case.bvh, o, d, algorithm="full", cull="distance", **args)
        cull, watertight = case.cull, True  # claimed for every intersector asked for
    else:
        cull = case.cull if case.cull in protocol.culls_of(impl) else "none"
        got = _trace(case, impl, k=case.k, cull=cull)
        full = _trace(case, impl)
        fcull = _trace(case, impl, cull="distance") if "distance" in protocol.culls_of(impl) else full
        watertight = protocol.declares(impl, "watertight")
    kinds = [hc.KINDS[k] for k in r.kind]
    for other, name in ((full, "F"), (fcull, "F+cull")):
        for f, differ in P.hit_fields_differ(P.runs_of(got), P.runs_of(other), bits=True).items():
            bad = np.flatnonzero(differ)
            if bad.size:
                i = int(bad[0])
                raise AssertionError(
                    f"{_name(impl, case.k, cull)} and {name} differ on ray {i} ({kinds[i]}), "
                    f"field {f}: t={got.t[i]!r}/{other.t[i]!r} prim={got.prim[i]}/{other.prim[i]}"
                    f"\n{case.describe()}")
    inside = np.isin(np.asarray(kinds), INSIDE_KINDS)
    missed = np.flatnonzero(inside & (got.prim < 0)) if watertight else np.array([], int)
    assert missed.size == 0, (f"ray {int(missed[0])} ({kinds[int(missed[0])]}) from inside "
                              f"{case.mesh} missed\n{case.describe()}")
    return {"rays": len(r), "inside": int(inside.sum())}


PARITY_KINDS = INSIDE_KINDS + ("face-point", "face-vertex", "face-edge")
"""The hard-case rays :func:`hard_cases_all_hits_parity` judges: from inside (random, at
vertices, at edge midpoints; in the direction classes of :func:`properties.hard_cases.direction_rays`:
zero, -0, subnormal and tiny components, axis rays, origins sharing the target's coordinates) and at points, vertices and edges of axis-aligned faces (from
inside or outside). Not judged: axis-parallel rays (their origins lie in face planes), in-plane
and grazing rays (a ray in a triangle's plane has no well-conditioned hit distance: whether that
triangle's hit counts before or after the origin is not decided by the inside test), rays from
the surface and invalid ones."""


def hard_cases_all_hits_parity(case, *, intersector: str = "watertight", impl=None):
    """Exactly once (issue 23) on the hard cases: on a closed embedded mesh in a hard placement
    (offset 1e5, scale 1e-6 or 1e6, float32 vertices), every ray of :data:`PARITY_KINDS` whose
    origin is off the surface (see :func:`all_hits_parity`: the winding number within 1e-6 of an
    integer, at least 1e-3 diagonals from the surface; 1e-3 is what the placements' quantisation
    allows, as for :func:`properties.hard_cases.interior_points`) has an all-hits count over
    [0, inf) of its winding number's parity, for F and R(k) (the watertight test): a ray through
    a vertex or an edge midpoint crosses the surface there once, from inside and from outside,
    at silhouette vertices and edges too (where the count is even).

    Preconditions: those stated; not judged for other rays. ``intersector`` "moller-trumbore"
    (not exactly once) lets the property show that it can fail.

    For an implementation: stated for one that declares ``exactly_once = True`` (and so the
    "all" query); its all-hits F and R(k), judged where it reports ``n_hits``."""
    from . import hard_cases as hc

    r = case.rays
    kinds = [hc.KINDS[k] for k in r.kind]
    v, f = case.hard.vertices, case.hard.faces  # closed by vertex id, as the sheared surface is
    judged, w = _off_surface_rays((v, f, hc.edge_balance(f)[0].size == 0), r.origins, r.directions,
                                  r.tmin, r.tmax, margin=1e-3, inside=False)
    judged &= np.isin(np.asarray(kinds), PARITY_KINDS)
    if not judged.any():
        return {"judged": 0}
    if impl is not None:
        return _own_parity(case, impl, judged, w, case.mesh, kinds)
    o, d = r.origins.astype(np.float32), r.directions.astype(np.float32)
    args = dict(padded=case.padded, width=case.width, tmin=r.tmin.astype(np.float32),
                tmax=r.tmax.astype(np.float32), query="all", intersector=intersector)
    counts = {"all-hits F": harness.trace(case.bvh, o, d, algorithm="full", **args).n_hits,
              f"all-hits R({case.k})": harness.trace(case.bvh, o, d, algorithm="restart", k=case.k,
                                                     **args).n_hits}
    _assert_parity(counts, judged, w, case.mesh, case.describe, kinds)
    return {"judged": int(judged.sum())}


def _own_parity(case, impl, judged, w, geometry, kinds) -> dict:
    """The parity clause for an implementation: stated where it declares ``exactly_once``,
    judged on its own all-hits counts where it reports ``n_hits``."""
    if not protocol.declares(impl, "exactly_once"):
        return {"judged": 0, "skipped": "not declared exactly_once"}
    counts = _own_counts(case, impl)
    if counts is None:
        return {"judged": 0, "skipped": "n_hits not reported"}
    _assert_parity(counts, judged, w, geometry, case.describe, kinds)
    return {"judged": int(judged.sum())}


def _own_counts(case, impl):
    """An implementation's all-hits counts, {"all-hits F": [R], "all-hits R(k)": [R]}, or
    None where it does not report ``n_hits``."""
    counts = {}
    for name, k in (("F", None), (f"R({case.k})", case.k)):
        r = _trace(case, impl, k=k, query="all")
        if r.n_hits is None:
            return None
        counts[_name(impl, k, query="all")] = np.asarray(r.n_hits)
    return counts


def _promises(*names):
    """Mark a theorem as stated only for implementations that declare ``names`` (of
    :data:`properties.protocol.INTERSECTOR`): ``trail check --impl`` reports it as not stated
    for the others (:func:`properties.runner.run_theorem`)."""
    def mark(fn):
        fn.promises = tuple(names)
        return fn
    return mark


_promises("exactly_once")(hard_cases_all_hits_parity)

HARD_THEOREMS = {"hard_cases_bit_identical": hard_cases_bit_identical,
                 "hard_cases_all_hits_parity": hard_cases_all_hits_parity}


# ---- Watertight at every scale (issue 14) ---------------------------------------------------

INSIDE_MARGIN = 1e-4  # of the bounding-box diagonal: how far from the surface an origin must be


def _closed_mesh(triangles):
    """(vertices float64 [V, 3], faces int64 [F, 3]) of a triangle soup, vertices identified by
    their exact coordinates, and whether it is a closed 2-chain (every edge's uses cancel:
    :func:`properties.hard_cases.edge_balance`)."""
    from . import hard_cases as hc

    tri = np.asarray(triangles, np.float64).reshape(-1, 3)
    v, f = np.unique(tri, axis=0, return_inverse=True)
    f = f.reshape(-1, 3).astype(np.int64)
    return v, f, hc.edge_balance(f)[0].size == 0


def _off_surface_rays(mesh, origins, directions, tmin, tmax, *, margin: float, inside: bool):
    """(judged bool [R], winding numbers float64 [R]) for rays against ``mesh`` = (vertices
    float64 [V, 3], faces [F, 3], closed: whether the faces form a closed 2-chain): judged where
    the mesh is closed, the ray is valid (finite, non-zero direction) with tmin <= 0 and
    tmax = +inf, its origin's winding number (float64) is within 1e-6 of an integer (non-zero
    with ``inside``) and the origin is at least ``margin`` bounding-box diagonals from the
    surface. Nothing is judged on an open mesh."""
    from . import hard_cases as hc

    n = len(origins)
    v, f, closed = mesh
    if not closed or n == 0:
        return np.zeros(n, bool), np.zeros(n)
    o = np.asarray(origins, np.float64)
    d = np.asarray(directions, np.float64)
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    valid = (np.isfinite(o).all(1) & np.isfinite(d).all(1) & (d != 0).any(1)
             & (np.asarray(tmin) <= 0) & (np.asarray(tmax) == np.inf))
    w = np.where(valid, hc.winding_numbers(v, f, np.where(valid[:, None], o, 0.0)), 0.0)
    judged = valid & (np.abs(w - np.round(w)) < 1e-6) & ((np.round(w) != 0) | (not inside))
    if judged.any():
        far = hc.surface_distance(v, f, o[judged], within=margin * diag) >= margin * diag
        judged[np.flatnonzero(judged)[~far]] = False
    return judged, w


@_promises("watertight")
def rays_from_inside_hit(case: Case, *, margin: float = INSIDE_MARGIN,
                         intersector: str = "watertight", impl=None):
    """Watertightness (issue 14). Every ray whose origin is strictly inside a closed mesh hits,
    at every placement: R(k) for every culling variant, F, F+cull and the brute force all return
    a hit (prim >= 0, finite t >= tmin), whatever the mesh's T-junctions (closed by exactly
    degenerate slivers), overlaps, duplicates and zero-area triangles.

    Preconditions, judged per ray (a ray or case outside them is not judged; the count is
    returned):

    - the case's triangles form a closed 2-chain: with vertices identified by their exact
      coordinates, every edge's uses cancel (so the winding number is an integer off the surface);
    - the origin's generalised winding number (float64, on the float32 triangles) is within 1e-6
      of a non-zero integer, and its distance to the surface is at least ``margin`` times the
      triangles' bounding-box diagonal (default 1e-4). The margin is what rounding needs: the
      watertight test decides exactly for the sheared float vertices, which are the vertices of
      a mesh moved by a few ulps of |v - o| (each vertex once, so that mesh is closed too, and the
      origin has the same winding number in it); the hit's t is then within a few ulps of |v - o|
      of a point of the surface at least ``margin`` away, hence positive;
    - a valid ray (finite, non-zero direction) with tmin <= 0 and tmax = +inf.

    ``intersector`` "moller-trumbore" (not watertight) lets the property show that it can fail.

    For an implementation: stated for one that declares ``watertight = True``
    (:mod:`properties.protocol`); its F, F+cull (if declared) and R(k) for every culling
    variant it declares must hit every judged ray.
    """
    if impl is not None and not protocol.declares(impl, "watertight"):
        return {"judged": 0, "skipped": "not declared watertight"}
    judged, w = _off_surface_rays(_closed_mesh(case.triangles), case.origins, case.directions,
                                  case.tmin, case.tmax, margin=margin, inside=True)
    if not judged.any():
        return {"judged": 0}
    for name, r in _closest_runs(case, impl, intersector):
        missed = np.flatnonzero(judged & ~((r.prim >= 0) & np.isfinite(r.t)))
        if missed.size:
            i = int(missed[0])
            raise AssertionError(
                f"{name} misses ray {i} ({case.ray_kinds[i]}) from inside the closed mesh "
                f"(winding number {w[i]:.6f}, {missed.size} of {int(judged.sum())} judged rays "
                f"missed): origin {[float(x).hex() for x in case.origins[i]]} direction "
                f"{[float(x).hex() for x in case.directions[i]]}\n{case.describe()}")
    return {"judged": int(judged.sum())}


# ---- Exactly once (issue 23) -------------------------------------------------------------


def _assert_parity(counts, judged, w, where, describe, kinds):
    """Every judged ray's hit count (``counts``: name -> int [R]) has the parity of its origin's
    winding number ``w`` [R]; ``where``: the mesh, for the message."""
    for name, n in counts.items():
        bad = np.flatnonzero(judged & ((n % 2) != (np.round(w).astype(np.int64) % 2)))
        if bad.size:
            i = int(bad[0])
            raise AssertionError(
                f"{name} counts {int(n[i])} hits on ray {i} ({kinds[i]}) from a point of winding "
                f"number {w[i]:.6f} of {where}: the parity is wrong ({bad.size} of "
                f"{int(judged.sum())} judged rays), a crossing counted twice or not at all"
                f"\n{describe()}")


@_promises("exactly_once")
def all_hits_parity(case: Case, *, margin: float = INSIDE_MARGIN, intersector: str = "watertight",
                    impl=None):
    """Exactly once (issue 23), on closed meshes. The all-hits count over [0, inf) of every
    judged ray (F and R(k), the watertight test) has the parity of the number of times the ray
    crosses the surface: odd from inside, even from outside (the winding number's parity),
    whatever the mesh's T-junctions, overlaps, duplicates and zero-area triangles. It holds
    because the watertight test decides each triangle exactly for the sheared float vertices
    (every vertex sheared once, so the sheared surface is closed too) and breaks every tie at a
    shared edge or vertex the same way for every triangle (:func:`trail.intersect.edge_sign`):
    the count is that of one generic ray, which crosses a closed surface a number of times of
    the winding number's parity. A crossing counted twice (both triangles of an edge accepting
    the ray) makes it even; a missed one too.

    Preconditions, per ray, as :func:`rays_from_inside_hit` states them (a closed 2-chain, the
    origin's winding number within 1e-6 of an integer, here zero included, and at least
    ``margin`` diagonals from the surface, a valid ray over [tmin <= 0, +inf)); the rays of
    :func:`properties.hard_case_strategies.closed_mesh_cases` are aimed at vertices, edge
    midpoints, T-junction vertices and split edges, none lies in a face's plane (where the hit
    distance itself is ill-conditioned, see :func:`hard_cases_all_hits_parity`). Within
    :func:`trail.intersect.edges_exact`'s exact range (the placements of
    :data:`properties.hard_cases.PLACEMENTS` are inside it).

    ``intersector`` "moller-trumbore" (not exactly once) lets the property show that it can fail.

    For an implementation: stated for one that declares ``exactly_once = True`` (and so the
    "all" query); its all-hits F and R(k), judged where it reports ``n_hits``."""
    judged, w = _off_surface_rays(_closed_mesh(case.triangles), case.origins, case.directions,
                                  case.tmin, case.tmax, margin=margin, inside=False)
    if not judged.any():
        return {"judged": 0}
    if impl is not None:
        return _own_parity(case, impl, judged, w, case.geometry, case.ray_kinds)
    counts = {f"all-hits {name}": _run(case, algorithm, query="all", intersector=intersector, **kw).n_hits
              for name, algorithm, kw in (("F", "full", {}), (f"R({case.k})", "restart", dict(k=case.k)))}
    _assert_parity(counts, judged, w, case.geometry, case.describe, case.ray_kinds)
    return {"judged": int(judged.sum())}


def _closest_runs(case, impl, intersector):
    """(name, result) of every closest-hit traversal the watertight theorems run: trail's own
    (``impl`` None: brute force, F, F+cull, R(k) for every cull, with ``intersector``), or an
    implementation's F, F+cull and R(k) for the culls it declares."""
    if impl is None:
        runs = [("brute force", "brute", {}), ("F", "full", {}), ("F+cull", "full", dict(cull="distance"))]
        runs += [(f"R({case.k}, cull={c})", "restart", dict(k=case.k, cull=c)) for c in CULLS]
        for name, algorithm, kw in runs:
            yield name, _run(case, algorithm, intersector=intersector, **kw)
        return
    culls = _culls(impl)
    yield _name(impl), _trace(case, impl)
    if "distance" in culls:
        yield _name(impl, cull="distance"), _trace(case, impl, cull="distance")
    for c in culls:
        yield _name(impl, case.k, c), _trace(case, impl, k=case.k, cull=c)


@_promises("watertight")
def conformance_square_hits_once(case: Case, *, intersector: str = "watertight", impl=None):
    """The CTS-style tessellated square (:func:`properties.hard_case_strategies.square_cases`,
    after the Vulkan CTS watertightness tests): ``cells`` x ``cells`` cells of two triangles, the
    diagonal drawn at random per cell, vertices at random depths or all coplanar; rays along +z
    through pixel centres (many exactly on a diagonal), every interior grid vertex and edge
    midpoint. Every ray crosses the square exactly once, so: every closest-hit traversal (brute
    force, F, F+cull, R(k) for every cull) hits it (watertight), and the all-hits count of F and
    R(k) is exactly 1 (exactly once: a diagonal or a vertex is not counted twice).

    For an implementation: stated for one that declares ``watertight = True`` (the closest
    hits); the counts are judged where it declares ``exactly_once = True`` and reports
    ``n_hits``. Preconditions: none (every ray of the square is judged)."""
    if impl is not None and not protocol.declares(impl, "watertight"):
        return {"judged": 0, "skipped": "not declared watertight"}
    n = len(case.origins)
    for name, r in _closest_runs(case, impl, intersector):
        missed = np.flatnonzero(~((r.prim >= 0) & np.isfinite(r.t)))
        if missed.size:
            i = int(missed[0])
            raise AssertionError(
                f"{name} misses ray {i} ({case.ray_kinds[i]}) through the tessellated square "
                f"({missed.size} of {n} rays missed): origin {[float(x).hex() for x in case.origins[i]]} "
                f"direction {[float(x).hex() for x in case.directions[i]]}\n{case.describe()}")
    if impl is None:
        counts = {f"all-hits {name}": _run(case, algorithm, query="all", intersector=intersector, **kw).n_hits
                  for name, algorithm, kw in (("F", "full", {}), (f"R({case.k})", "restart", dict(k=case.k)))}
    elif protocol.declares(impl, "exactly_once"):
        counts = _own_counts(case, impl) or {}
    else:
        counts = {}
    for name, c in counts.items():
        bad = np.flatnonzero(np.asarray(c) != 1)
        if bad.size:
            i = int(bad[0])
            raise AssertionError(
                f"{name} counts {int(c[i])} hits on ray {i} ({case.ray_kinds[i]}) through the "
                f"tessellated square, which it crosses once ({bad.size} of {n} rays): origin "
                f"{[float(x).hex() for x in case.origins[i]]}\n{case.describe()}")
    return {"judged": n}


CLOSED_MESH_THEOREMS = {"rays_from_inside_hit": rays_from_inside_hit, "all_hits_parity": all_hits_parity}
"""Theorems on closed meshes (cases: :func:`properties.hard_case_strategies.closed_mesh_cases`)."""

SQUARE_THEOREMS = {"conformance_square_hits_once": conformance_square_hits_once}
"""Theorems on the tessellated square (cases: :func:`properties.hard_case_strategies.square_cases`)."""

REPLAYABLE = {**THEOREMS, **CLOSED_MESH_THEOREMS, **SQUARE_THEOREMS}
"""Every theorem of a :class:`properties.strategies.Case`: what a repro file may name."""
