"""Bring your own traversal: the protocol through which the theorems check any implementation.

An implementation is any object with the attributes and the one method of :class:`Traversal`.
The harness hands it a BVH as plain numpy arrays (:class:`Arrays`), rays (:class:`Rays`), a
short-stack size ``k`` (``None``: a full stack) and a culling variant and a query kind it
declared; it answers per ray (:class:`Answer`): the closest hit (t, prim) and the leaves it
visited in order, optionally barycentrics, steps, restarts, deepest stack use and hit counts.
Trail's own JAX kernels are one implementation (:data:`properties.harness.TRAIL`);
:mod:`properties.reference` (float64 NumPy) and :mod:`properties.c_abi` (C through ctypes)
are two more. ``docs/byo-traversal.md`` walks through writing one.

The arrays (the one description of the layout)
----------------------------------------------
.. code-block:: text

    # layout-diagram-begin
    node row n of an N-wide BVH (N = 4 here); node 0 is the root, on level 0
    +----------------+----------------+----------------+----------------+
    | slot 0         | slot 1         | slot 2         | slot 3         |
    | kind  NODE (1) | kind  LEAF (2) | kind EMPTY (0) | kind  LEAF (2) |
    | index 3 -------+-> node row 3   | index 0        | index 0        |
    | count 0        | index 5        | count 0        | count 1        |
    |                | count 2        |                |                |
    | lo, hi: box    | lo, hi: box    | lo=+inf,hi=-inf| lo, hi: box    |
    +----------------+-------+--------+----------------+-------+--------+
                             |                                 |
             tri[5], tri[6] <+  (rows index ... index+count-1) +> tri[0]
             prim[5], prim[6]   (the ids a hit reports)           prim[0]

    kind  [M, N] int8    EMPTY 0, NODE 1, LEAF 2
    index [M, N] int32   NODE: the child's row (always > n); LEAF: its first triangle row
    count [M, N] int32   LEAF: its triangles, 1 ... 16; otherwise 0
    lo, hi [M, N, 3] float32   the slot's box (EMPTY: lo = +inf, hi = -inf in every axis)
    tri   [P, 3, 3] float32    triangle rows: 3 vertices x (x, y, z)
    prim  [P] int32            the id a hit on that row reports (-1: a padding row, in no leaf)
    width N (2 ... 16), depth (levels holding interior nodes: what a restart trail needs)
    a leaf's name in Answer.leaves: its index, the first triangle row (unique per leaf)
    # layout-diagram-end

Every box bounds everything below it (validated before any implementation sees it); boxes
need not be tight, and sibling boxes may overlap. Rows that the root does not reach are
all-EMPTY padding. The order an implementation visits children in is its own business, but
the theorems are stated for the order of the paper: hit children by (entry distance, slot),
ties in t going to the smaller prim.

The rays: ``origins``, ``directions`` [R, 3] float32, ``tmin``, ``tmax`` [R] float32. A ray
with a NaN or inf component, a zero direction, a NaN bound or tmin > tmax must miss.

What is compared, and how
-------------------------
Every theorem is stated against the implementation's own full-stack mode (k = None), so it
holds whatever the implementation's arithmetic: R(k) and F return the same t and prim, bit for
bit (a restart re-descends with the same arithmetic, so any difference is a bug), and the
visit-set relations hold between them. Against trail's brute force and Embree, ``compare``
says how: ``"bitwise"`` (the default: the same t and prim bits, and u, v when reported, as
trail's own float32 arithmetic gives) or ``"prim"`` (the same primitive away from ties, grazes
and the interval's ends, t within ``t_tolerance`` relative: an implementation with arithmetic
of its own).
"""

from __future__ import annotations

import dataclasses
import importlib
import sys
from typing import Any, Optional, Protocol, Sequence, runtime_checkable

import numpy as np

EMPTY, NODE, LEAF = 0, 1, 2
CULLS = ("none", "distance", "parent")
QUERIES = ("closest", "any", "all")
COMPARES = ("bitwise", "prim")
T_TIES = ("smaller-prim", "any")
INTERSECTOR = ("watertight", "exactly_once", "t_ties")  # what an intersector declares

__all__ = ["Answer", "Arrays", "COMPARES", "CULLS", "QUERIES", "Rays", "T_TIES", "Traversal",
           "arrays_of", "intersector_of", "load", "normalize", "rays_of", "run", "run_batch",
           "spec_of", "validate"]


@dataclasses.dataclass(frozen=True, eq=False)
class Arrays:
    """A BVH as plain numpy arrays (the layout above). ``cache`` is the harness's: trail's own
    adapter keeps the JAX BVH these arrays came from there; an implementation may ignore it."""

    kind: np.ndarray
    index: np.ndarray
    count: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    tri: np.ndarray
    prim: np.ndarray
    width: int
    depth: int
    cache: dict = dataclasses.field(default_factory=dict, repr=False)

    @property
    def num_nodes(self) -> int:
        return int(self.kind.shape[0])

    @property
    def full_stack_size(self) -> int:
        """The most entries a full stack can hold: N - 1 pushed per interior level."""
        return max(1, self.depth * (self.width - 1))

    @classmethod
    def from_bvh(cls, bvh, *, width: Optional[int] = None, padded=None) -> "Arrays":
        """The arrays of a :class:`trail.BVH` (float32), cut to ``width`` slots (default its own;
        a BVH padded wider holds only EMPTY slots past its true width)."""
        a = bvh.to_numpy()
        n = bvh.width if width is None else int(width)
        if a["tri"].dtype != np.float32:
            raise ValueError(f"the protocol hands float32 arrays; this BVH is {a['tri'].dtype}")
        if (a["kind"][:, n:] != EMPTY).any():
            raise ValueError(f"width={n}: the BVH uses slots past it")
        cut = {f: np.ascontiguousarray(a[f][:, :n]) for f in ("kind", "index", "count", "lo", "hi")}
        return cls(kind=cut["kind"].astype(np.int8), index=cut["index"].astype(np.int32),
                   count=cut["count"].astype(np.int32), lo=cut["lo"], hi=cut["hi"],
                   tri=np.ascontiguousarray(a["tri"]), prim=a["prim"].astype(np.int32), width=n,
                   depth=int(bvh.depth), cache={"bvh": bvh, "padded": padded})


@dataclasses.dataclass(frozen=True, eq=False)
class Rays:
    """R rays: ``origins``, ``directions`` [R, 3] float32; ``tmin``, ``tmax`` [R] float32."""

    origins: np.ndarray
    directions: np.ndarray
    tmin: np.ndarray
    tmax: np.ndarray

    def __len__(self) -> int:
        return int(self.origins.shape[0])


@dataclasses.dataclass
class Answer:
    """What an implementation returns for R rays.

    Required: ``t`` [R] float (+inf on a miss), ``prim`` [R] int (-1 on a miss), ``leaves``: R
    sequences of the leaves visited, in visit order, each named by its ``index`` (first triangle
    row), or an int array [R, V] padded with -1 plus ``n_leaves`` [R] (which may exceed V when
    only the first V were recorded: those rays are not judged on their leaves).
    Optional (None: not reported, and the theorems that need it do not judge it): ``u``, ``v``
    [R] barycentrics (hit = (1-u-v) v0 + u v1 + v v2); ``steps`` [R] (interior-node plus leaf
    visits), ``restarts`` [R] (re-descents from the root), ``max_stack`` [R] (deepest short-stack
    use, in entries), ``n_hits`` [R] (all-hits queries: hits in [tmin, tmax]), ``exhausted`` [R]
    bool (gave up at an iteration cap of its own)."""

    t: Any
    prim: Any
    leaves: Any
    n_leaves: Any = None
    u: Any = None
    v: Any = None
    steps: Any = None
    restarts: Any = None
    max_stack: Any = None
    n_hits: Any = None
    exhausted: Any = None


@runtime_checkable
class Traversal(Protocol):
    """A traversal the theorems can check (see the module docstring for the arrays).

    ``culls``: the culling variants it implements, a subset of :data:`CULLS` holding "none"
    ("distance": each short-stack entry keeps its entry distance and is skipped at pop once a
    closer hit exists; "parent": the node itself is pushed and re-intersected at pop).
    ``queries``: a subset of :data:`QUERIES` holding "closest" ("any": stop at the first leaf
    with a hit; "all": never shrink the interval, count every hit). ``compare`` and
    ``t_tolerance``: how its closest hits are judged against other arithmetic (module
    docstring). ``trace(bvh, rays, k=, cull=, query=)``: k an int 0 ... 32 (a short stack of k
    entries) or None (a full stack: F; asked only with cull "none" or "distance", the latter
    F+cull).

    What the intersector promises (optional, :func:`intersector_of` fills the defaults):
    ``watertight`` (default False): every ray from strictly inside a closed mesh hits, at every
    placement and for rays through vertices and edges (the hard-case theorems
    ``rays_from_inside_hit``, ``hard_cases_bit_identical``'s inside rays and the conformance
    square are stated for it); ``exactly_once`` (default False, needs ``watertight`` and the
    "all" query): a ray crossing a closed surface is counted once per crossing, so the
    all-hits count has the winding number's parity (``all_hits_parity``,
    ``hard_cases_all_hits_parity``) and each ray of the conformance square hits exactly one
    triangle; ``t_ties`` (default "smaller-prim"): which of several triangles hit at one t a
    closest-hit query returns, "smaller-prim" (the paper's rule, judged by ``trail prove``'s
    tied configurations) or "any" (any of them; only with ``compare = "prim"``).

    ``trace_batch(bvhs, rays, *, k, cull, query)`` (optional): many trees in one call,
    ``bvhs`` a list of :class:`Arrays` and ``rays`` a list of :class:`Rays` of the same length
    (tree i's rays), answered by one :class:`Answer` over the rays of all trees in order
    (tree 0's first; each leaf named in its own tree's rows). When present every command calls
    it (``trail check`` and ``trail fuzz`` with one tree, ``trail prove`` with thousands);
    without it they loop over ``trace``."""

    culls: Sequence[str]
    queries: Sequence[str]
    compare: str
    t_tolerance: float

    def trace(self, bvh: Arrays, rays: Rays, *, k: Optional[int], cull: str, query: str) -> Answer:
        ...


def validate(impl) -> Any:
    """``impl`` if it has what :class:`Traversal` asks for, else a ValueError naming the gap."""
    name = type(impl).__name__
    if not callable(getattr(impl, "trace", None)):
        raise ValueError(f"{name} has no trace(bvh, rays, *, k, cull, query) method")
    culls = tuple(getattr(impl, "culls", ("none",)))
    queries = tuple(getattr(impl, "queries", ("closest",)))
    bad = [c for c in culls if c not in CULLS]
    if bad or "none" not in culls:
        raise ValueError(f"{name}.culls={culls!r}: must hold 'none' and only names from {CULLS}")
    bad = [q for q in queries if q not in QUERIES]
    if bad or "closest" not in queries:
        raise ValueError(f"{name}.queries={queries!r}: must hold 'closest' and only names from {QUERIES}")
    compare = getattr(impl, "compare", "bitwise")
    if compare not in COMPARES:
        raise ValueError(f"{name}.compare={compare!r} is not one of {COMPARES}")
    tol = float(getattr(impl, "t_tolerance", 0.0))
    if not (tol >= 0 and np.isfinite(tol)):
        raise ValueError(f"{name}.t_tolerance={tol!r} must be a finite number >= 0")
    if compare == "prim" and tol == 0:
        raise ValueError(f"{name}.compare='prim' needs t_tolerance > 0 (relative), got 0")
    batch = getattr(impl, "trace_batch", None)
    if batch is not None and not callable(batch):
        raise ValueError(f"{name}.trace_batch is not callable: trace_batch(bvhs, rays, *, k, cull, "
                         "query) or leave it out")
    for flag in ("watertight", "exactly_once"):
        value = getattr(impl, flag, False)
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{name}.{flag}={value!r} must be True or False")
    declared = intersector_of(impl)
    if declared["exactly_once"] and not declared["watertight"]:
        raise ValueError(f"{name}.exactly_once=True needs watertight=True (a crossing counted "
                         "once is never missed)")
    if declared["exactly_once"] and "all" not in queries:
        raise ValueError(f"{name}.exactly_once=True needs the 'all' query (the all-hits count is "
                         f"what is judged); queries={queries!r}")
    if declared["t_ties"] not in T_TIES:
        raise ValueError(f"{name}.t_ties={declared['t_ties']!r} is not one of {T_TIES}")
    if declared["t_ties"] == "any" and compare == "bitwise":
        raise ValueError(f"{name}.t_ties='any' with compare='bitwise': bit for bit with trail means "
                         "ties go to the smaller prim; use compare='prim' or t_ties='smaller-prim'")
    return impl


def intersector_of(impl) -> dict:
    """What ``impl``'s intersector declares: {"watertight": bool, "exactly_once": bool,
    "t_ties": str}, the defaults (False, False, "smaller-prim") filled in. Trail's own kernels
    (None) declare True, True, "smaller-prim"."""
    if impl is None:
        return {"watertight": True, "exactly_once": True, "t_ties": "smaller-prim"}
    return {"watertight": bool(getattr(impl, "watertight", False)),
            "exactly_once": bool(getattr(impl, "exactly_once", False)),
            "t_ties": getattr(impl, "t_ties", "smaller-prim")}


def declares(impl, *promises) -> bool:
    """Whether ``impl`` declares every one of ``promises`` ("watertight", "exactly_once")."""
    got = intersector_of(impl)
    return all(bool(got[p]) for p in promises)


def culls_of(impl) -> tuple:
    return tuple(getattr(impl, "culls", ("none",)))


def queries_of(impl) -> tuple:
    return tuple(getattr(impl, "queries", ("closest",)))


def compare_of(impl) -> tuple:
    """(compare, t_tolerance) with the defaults filled in."""
    return getattr(impl, "compare", "bitwise"), float(getattr(impl, "t_tolerance", 0.0))


# --------------------------------------------------------------------------------- naming

_SPECS: dict = {}  # id(object) -> "MODULE:NAME" it was loaded as


def load(spec: str):
    """The implementation named ``MODULE:NAME`` (an object, or a class called without
    arguments), validated. ``MODULE`` is imported as ``import MODULE`` would (the current
    folder first, as ``python -m`` does)."""
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise ValueError(f"impl={spec!r}: expected MODULE:NAME, e.g. properties.reference:traversal")
    mod_name, attr = spec.split(":")
    if "" not in sys.path:
        sys.path.insert(0, "")
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as e:
        raise ValueError(f"impl={spec!r}: cannot import {mod_name} ({e})") from e
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"impl={spec!r}: {obj.__name__ if hasattr(obj, '__name__') else obj} "
                             f"has no attribute {part!r}")
        obj = getattr(obj, part)
    if isinstance(obj, type):
        obj = obj()
    validate(obj)
    _SPECS[id(obj)] = spec
    return obj


def spec_of(impl) -> Optional[str]:
    """The ``MODULE:NAME`` that :func:`load` gives ``impl`` back for, or None: how it was
    loaded, else the module-level name that holds it, else its class if that takes no
    arguments. None for trail's own kernels (the default everywhere)."""
    if impl is None:
        return None
    if id(impl) in _SPECS:
        return _SPECS[id(impl)]
    mod = sys.modules.get(type(impl).__module__)
    if mod is not None:
        for name, value in vars(mod).items():
            if value is impl and not name.startswith("_"):
                return f"{mod.__name__}:{name}"
        cls = type(impl)
        if getattr(mod, cls.__name__, None) is cls:
            import inspect

            try:
                required = [p for p in inspect.signature(cls).parameters.values()
                            if p.default is p.empty and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)]
            except (TypeError, ValueError):
                return None
            return None if required else f"{mod.__name__}:{cls.__name__}"
    return None


# --------------------------------------------------------------------------------- running

def arrays_of(case) -> Arrays:
    """The :class:`Arrays` of a property case (cached on it): its BVH cut to the case's width."""
    got = getattr(case, "_arrays", None)
    if got is None:
        padded = getattr(case, "padded", None) or getattr(case, "_padded", None)
        got = Arrays.from_bvh(case.bvh, width=int(case.width), padded=padded)
        case._arrays = got
    return got


def rays_of(case) -> Rays:
    """The :class:`Rays` of a property case: a generated case's rays with their intervals, a
    mesh case's (interval [0, inf)) or a hard case's (``case.rays``)."""
    if not hasattr(case, "origins") and hasattr(case, "rays"):
        r = case.rays
        o, d, t0, t1 = r.origins, r.directions, r.tmin, r.tmax
    else:
        o, d = case.origins, case.directions
        n = len(o)
        t0 = getattr(case, "tmin", None)
        t1 = getattr(case, "tmax", None)
        t0 = np.zeros(n) if t0 is None else t0
        t1 = np.full(n, np.inf) if t1 is None else t1
    with np.errstate(over="ignore", invalid="ignore"):
        return Rays(np.asarray(o, np.float32).reshape(-1, 3), np.asarray(d, np.float32).reshape(-1, 3),
                    np.asarray(t0, np.float32).reshape(-1), np.asarray(t1, np.float32).reshape(-1))


def _check_call(impl, k, cull, query):
    """A variant the implementation declares (and no full stack with the parent variant)."""
    if cull not in culls_of(impl):
        raise ValueError(f"cull={cull!r} is not among {type(impl).__name__}.culls={culls_of(impl)}")
    if query not in queries_of(impl):
        raise ValueError(f"query={query!r} is not among {type(impl).__name__}.queries={queries_of(impl)}")
    if k is None and cull == "parent":
        raise ValueError("k=None (a full stack) is asked only with cull 'none' or 'distance'")


def run(impl, bvh: Arrays, rays: Rays, *, k: Optional[int], cull: str = "none",
        query: str = "closest"):
    """One call of ``impl.trace``, its answer checked and normalized into a
    :class:`properties.harness.Result` (fields an implementation did not report are None)."""
    _check_call(impl, k, cull, query)
    if getattr(impl, "trace_batch", None) is not None:  # the entry point prove calls, checked too
        return run_batch(impl, [bvh], [rays], k=k, cull=cull, query=query)
    return normalize(impl.trace(bvh, rays, k=k, cull=cull, query=query), len(rays),
                     where=f"{type(impl).__name__}.trace(k={k}, cull={cull!r}, query={query!r})")


def run_batch(impl, bvhs: Sequence[Arrays], rays: Sequence[Rays], *, k: Optional[int],
              cull: str = "none", query: str = "closest"):
    """Every tree of ``bvhs`` with its rays (``rays[i]`` for ``bvhs[i]``) in one
    :class:`properties.harness.Result` over all the rays in order: one call of
    ``impl.trace_batch`` where it has one, else one :func:`run` per tree, concatenated (visit
    records padded to the widest)."""
    if len(bvhs) != len(rays):
        raise ValueError(f"run_batch: {len(bvhs)} trees but {len(rays)} ray sets")
    batch = getattr(impl, "trace_batch", None)
    if batch is None:
        return concat_results([run(impl, b, r, k=k, cull=cull, query=query) for b, r in zip(bvhs, rays)])
    _check_call(impl, k, cull, query)
    n = sum(len(r) for r in rays)
    return normalize(batch(list(bvhs), list(rays), k=k, cull=cull, query=query), n,
                     where=f"{type(impl).__name__}.trace_batch({len(bvhs)} trees, k={k}, "
                           f"cull={cull!r}, query={query!r})")


def concat_results(results):
    """:class:`properties.harness.Result` s of consecutive rays as one (a field reported by
    only some is None; visit records padded with -1 to the widest)."""
    from trail.visit import Stats

    from .harness import Result

    def cat(xs):
        return None if any(x is None for x in xs) else np.concatenate([np.asarray(x) for x in xs])

    if len(results) == 1:
        return results[0]
    cap = max([1] + [r.leaves.shape[1] for r in results])
    sizes = [len(r.t) for r in results]
    leaves = np.full((sum(sizes), cap), -1, np.int32)
    at = 0
    for r, n in zip(results, sizes):
        leaves[at:at + n, :r.leaves.shape[1]] = r.leaves
        at += n
    stats = Stats(**{f: cat([getattr(r.stats, f) for r in results]) for f in Stats._fields})
    return Result(t=cat([r.t for r in results]), prim=cat([r.prim for r in results]),
                  u=cat([r.u for r in results]), v=cat([r.v for r in results]),
                  n_hits=cat([r.n_hits for r in results]), stats=stats, leaves=leaves,
                  n_leaves=cat([r.n_leaves for r in results]))


def normalize(answer, n: int, *, where: str = "answer"):
    """``answer`` (an :class:`Answer`, or a :class:`properties.harness.Result`, returned as it
    is) as a ``harness.Result`` of numpy arrays for ``n`` rays; ValueError naming the field
    whose shape or dtype is wrong."""
    from trail.visit import Stats

    from .harness import Result

    if isinstance(answer, Result):
        return answer
    if not isinstance(answer, Answer):
        raise ValueError(f"{where} returned {type(answer).__name__}, expected properties.protocol.Answer")

    def field(name, kind, required=False):
        x = getattr(answer, name)
        if x is None:
            if required:
                raise ValueError(f"{where}: Answer.{name} is required")
            return None
        a = np.asarray(x)
        if a.shape != (n,):
            raise ValueError(f"{where}: Answer.{name} has shape {a.shape}, expected ({n},)")
        if kind == "f" and a.dtype.kind != "f":
            raise ValueError(f"{where}: Answer.{name} has dtype {a.dtype}, expected a float dtype")
        if kind == "i" and a.dtype.kind not in "iu":
            raise ValueError(f"{where}: Answer.{name} has dtype {a.dtype}, expected an integer dtype")
        if kind == "b":
            a = a.astype(bool)
        elif kind == "i":
            a = a.astype(np.int32)
        return a

    t, prim = field("t", "f", True), field("prim", "i", True)
    leaves, n_leaves = _leaves(answer.leaves, answer.n_leaves, n, where)
    stats = Stats(steps=field("steps", "i"), leaves=n_leaves, prim_tests=None,
                  restarts=field("restarts", "i"), max_stack=field("max_stack", "i"), iterations=None,
                  exhausted=field("exhausted", "b"))
    return Result(t=t, prim=prim, u=field("u", "f"), v=field("v", "f"), n_hits=field("n_hits", "i"),
                  stats=stats, leaves=leaves, n_leaves=n_leaves)


def _leaves(leaves, n_leaves, n: int, where: str):
    if leaves is None:
        raise ValueError(f"{where}: Answer.leaves is required (the leaves each ray visited, in order)")
    if isinstance(leaves, np.ndarray) and leaves.ndim == 2:
        if leaves.shape[0] != n or leaves.dtype.kind not in "iu":
            raise ValueError(f"{where}: Answer.leaves has shape {leaves.shape} dtype {leaves.dtype}, "
                             f"expected [{n}, V] integers")
        counts = (np.asarray(n_leaves, np.int32) if n_leaves is not None
                  else (leaves >= 0).sum(axis=1).astype(np.int32))
        if counts.shape != (n,):
            raise ValueError(f"{where}: Answer.n_leaves has shape {counts.shape}, expected ({n},)")
        return leaves.astype(np.int32), counts
    seqs = [list(map(int, s)) for s in leaves]
    if len(seqs) != n:
        raise ValueError(f"{where}: Answer.leaves holds {len(seqs)} sequences for {n} rays")
    width = max([0] + [len(s) for s in seqs]) + 1  # one spare: a complete record never looks full
    out = np.full((n, width), -1, np.int32)
    for i, s in enumerate(seqs):
        out[i, :len(s)] = s
    return out, np.array([len(s) for s in seqs], np.int32)
