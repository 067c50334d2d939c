"""A C implementation of the short-stack traversal, plugged in through ctypes: the worked
example of ``docs/byo-traversal.md`` for anyone with a C, C++ or CUDA model.

``short_stack.c`` (beside this file) reads the arrays of :mod:`properties.protocol` straight
from numpy's buffers; :class:`CTraversal` compiles it (``cc``, or ``$CC``) into a temporary
folder when made, and answers :meth:`properties.Traversal.trace` by one call of its
``trace()`` and the optional ``trace_batch`` (many trees) by one call of its ``trace_batch()``,
the trees' arrays packed end to end and described by an array of ``bvh_t`` filled by numpy.
Check it with ``trail check --impl properties.c_abi:CTraversal``; ``trail prove --impl
properties.c_abi:CTraversal --bounds ci`` makes one call per variant for thousands of trees.

It declares what it implements and how to judge it: culling "none" and "distance" (not
"parent"), every query kind, ``compare = "prim"`` with ``t_tolerance = 1e-5`` (float32
arithmetic of its own: Moller-Trumbore, so neither watertight nor exactly once: ``watertight =
False``, ``exactly_once = False``; ties in t go to the smaller prim, ``t_ties = "smaller-prim"``).
"""

from __future__ import annotations

import ctypes
import os
import pathlib
import shutil
import subprocess
import tempfile

import numpy as np

from ..protocol import LEAF, Answer

SOURCE = pathlib.Path(__file__).with_name("short_stack.c")
FLAGS = ("-O2", "-std=c99", "-ffp-contract=off", "-shared", "-fPIC")

_i8, _i32, _f32 = ctypes.POINTER(ctypes.c_int8), ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(ctypes.c_float)


class BVH(ctypes.Structure):  # bvh_t in short_stack.c
    _fields_ = [("nodes", ctypes.c_int32), ("width", ctypes.c_int32), ("depth", ctypes.c_int32),
                ("kind", _i8), ("index", _i32), ("count", _i32), ("lo", _f32), ("hi", _f32),
                ("tri", _f32), ("prim", _i32)]


class Out(ctypes.Structure):  # out_t in short_stack.c
    _fields_ = [("t", _f32), ("prim", _i32), ("leaves", _i32), ("leaf_cap", ctypes.c_int32),
                ("n_leaves", _i32), ("steps", _i32), ("restarts", _i32), ("max_stack", _i32),
                ("n_hits", _i32), ("exhausted", _i8)]


def compiler():
    """The C compiler to use (``$CC``, else ``cc``, else ``gcc``), or None when there is none."""
    for name in filter(None, (os.environ.get("CC"), "cc", "gcc")):
        path = shutil.which(name)
        if path:
            return path
    return None


def build(folder=None, source=SOURCE) -> pathlib.Path:
    """Compile ``source`` (default ``short_stack.c``) into ``folder`` (default: a new temporary
    folder); the path of the shared library. RuntimeError when no compiler exists or the
    compile fails."""
    cc = compiler()
    if cc is None:
        raise RuntimeError("no C compiler found ($CC, cc or gcc): the C-ABI example needs one")
    folder = pathlib.Path(tempfile.mkdtemp(prefix="trail-c-abi-") if folder is None else folder)
    lib = folder / f"lib{pathlib.Path(source).stem}.so"
    done = subprocess.run([cc, *FLAGS, str(source), "-o", str(lib), "-lm"], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{cc} failed on {source}:\n{done.stderr}")
    return lib


def _ptr(a, kind):
    return a.ctypes.data_as(kind)


class CTraversal:
    """``short_stack.c`` as a :class:`properties.Traversal` (module docstring)."""

    culls = ("none", "distance")
    queries = ("closest", "any", "all")
    compare = "prim"
    t_tolerance = 1e-5
    watertight = False  # Moller-Trumbore: a ray through a shared edge may slip between triangles
    exactly_once = False
    t_ties = "smaller-prim"

    CULL = {"none": 0, "distance": 1}
    QUERY = {"closest": 0, "any": 1, "all": 2}

    def __init__(self, library=None):
        self.library = pathlib.Path(library) if library is not None else build()
        self.lib = ctypes.CDLL(str(self.library))
        self.lib.trace.restype = ctypes.c_int
        self.lib.trace.argtypes = [ctypes.POINTER(BVH), ctypes.c_int32, _f32, _f32, _f32, _f32,
                                   ctypes.c_int32, ctypes.c_int32, ctypes.c_int32, ctypes.POINTER(Out)]
        self.lib.trace_batch.restype = ctypes.c_int
        self.lib.trace_batch.argtypes = [ctypes.c_int32, ctypes.c_void_p, _i32, _f32, _f32, _f32, _f32,
                                         ctypes.c_int32, ctypes.c_int32, ctypes.c_int32, ctypes.POINTER(Out)]
        self._packed = None  # (the trees list, its packing): prove asks every variant of one list

    def trace(self, bvh, rays, *, k, cull="none", query="closest") -> Answer:
        c = np.ascontiguousarray
        held = bvh.cache.get("c_abi")  # the struct of pointers, made once per BVH
        if held is None:
            arrays = {f: c(getattr(bvh, f)) for f in ("kind", "index", "count", "lo", "hi", "tri", "prim")}
            held = bvh.cache["c_abi"] = (arrays, BVH(  # the arrays live as long as the struct
                bvh.num_nodes, bvh.width, bvh.depth, _ptr(arrays["kind"], _i8), _ptr(arrays["index"], _i32),
                _ptr(arrays["count"], _i32), _ptr(arrays["lo"], _f32), _ptr(arrays["hi"], _f32),
                _ptr(arrays["tri"], _f32), _ptr(arrays["prim"], _i32)))
        b = held[1]
        r = len(rays)
        cap = int((bvh.kind == LEAF).sum()) + 1  # a correct traversal visits each leaf once at most
        t = np.empty(r, np.float32)
        ints = {f: np.zeros(r, np.int32) for f in ("prim", "n_leaves", "steps", "restarts", "max_stack", "n_hits")}
        leaves = np.full((r, cap), -1, np.int32)
        exhausted = np.zeros(r, np.int8)
        out = Out(_ptr(t, _f32), _ptr(ints["prim"], _i32), _ptr(leaves, _i32), cap,
                  *(_ptr(ints[f], _i32) for f in ("n_leaves", "steps", "restarts", "max_stack", "n_hits")),
                  _ptr(exhausted, _i8))
        o, d, t0, t1 = (c(x, dtype=np.float32) for x in (rays.origins, rays.directions, rays.tmin, rays.tmax))
        status = self.lib.trace(ctypes.byref(b), r, _ptr(o, _f32), _ptr(d, _f32), _ptr(t0, _f32), _ptr(t1, _f32),
                                -1 if k is None else int(k), self.CULL[cull], self.QUERY[query], ctypes.byref(out))
        if status != 0:
            raise ValueError(f"short_stack.c trace() refused the BVH (status {status}: width or depth out of range)")
        return Answer(t=t, prim=ints["prim"], leaves=leaves, n_leaves=ints["n_leaves"], steps=ints["steps"],
                      restarts=ints["restarts"], max_stack=ints["max_stack"], n_hits=ints["n_hits"],
                      exhausted=exhausted.astype(bool))

    def trace_batch(self, bvhs, rays, *, k, cull="none", query="closest") -> Answer:
        """Every tree of ``bvhs`` with its rays in one call of ``trace_batch()`` (the
        protocol's optional batched call): one :class:`properties.Answer` over all the rays."""
        packed = self._packed
        if packed is None or packed[0] is not bvhs and [id(b) for b in bvhs] != packed[1]:
            packed = self._packed = (bvhs, [id(b) for b in bvhs], _pack(bvhs))
        trees, keep, cap = packed[2]
        c = np.ascontiguousarray
        counts = np.array([len(r) for r in rays], np.int32)
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        n = int(start[-1])
        cat = lambda f, shape: c(np.concatenate([getattr(r, f) for r in rays]).reshape(shape),  # noqa: E731
                                 dtype=np.float32)
        o, d, t0, t1 = cat("origins", (n, 3)), cat("directions", (n, 3)), cat("tmin", (n,)), cat("tmax", (n,))
        t = np.empty(n, np.float32)
        ints = {f: np.zeros(n, np.int32) for f in ("prim", "n_leaves", "steps", "restarts", "max_stack", "n_hits")}
        leaves = np.full((n, cap), -1, np.int32)
        exhausted = np.zeros(n, np.int8)
        out = Out(_ptr(t, _f32), _ptr(ints["prim"], _i32), _ptr(leaves, _i32), cap,
                  *(_ptr(ints[f], _i32) for f in ("n_leaves", "steps", "restarts", "max_stack", "n_hits")),
                  _ptr(exhausted, _i8))
        status = self.lib.trace_batch(len(bvhs), trees.ctypes.data, _ptr(start, _i32), _ptr(o, _f32),
                                      _ptr(d, _f32), _ptr(t0, _f32), _ptr(t1, _f32),
                                      -1 if k is None else int(k), self.CULL[cull], self.QUERY[query],
                                      ctypes.byref(out))
        del keep  # the packed arrays the pointers point into, alive until here
        if status != 0:
            raise ValueError(f"short_stack.c trace_batch() refused tree {status // 16} (status "
                             f"{status % 16}: width or depth out of range)")
        return Answer(t=t, prim=ints["prim"], leaves=leaves, n_leaves=ints["n_leaves"], steps=ints["steps"],
                      restarts=ints["restarts"], max_stack=ints["max_stack"], n_hits=ints["n_hits"],
                      exhausted=exhausted.astype(bool))


# bvh_t as a numpy record, so that an array of them is filled without a Python loop per tree
_BVH_DTYPE = np.dtype({"names": [f for f, _ in BVH._fields_],
                       "formats": [np.int32 if t is ctypes.c_int32 else np.uintp for _, t in BVH._fields_],
                       "offsets": [getattr(BVH, f).offset for f, _ in BVH._fields_],
                       "itemsize": ctypes.sizeof(BVH)})


def _pack(bvhs):
    """(bvh_t records [T], the packed arrays they point into, the leaf record capacity) of a
    list of :class:`properties.Arrays`: each field's arrays end to end, tree i's pointers at its
    own offset."""
    keep, rec = {}, np.zeros(len(bvhs), _BVH_DTYPE)
    rec["nodes"] = [b.num_nodes for b in bvhs]
    rec["width"] = [b.width for b in bvhs]
    rec["depth"] = [b.depth for b in bvhs]
    dtypes = {"kind": np.int8, "index": np.int32, "count": np.int32, "lo": np.float32, "hi": np.float32,
              "tri": np.float32, "prim": np.int32}
    for f, dt in dtypes.items():
        parts = [np.asarray(getattr(b, f), dt).reshape(-1) for b in bvhs]
        flat = keep[f] = np.ascontiguousarray(np.concatenate(parts)) if parts else np.zeros(1, dt)
        sizes = np.array([p.size for p in parts], np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]) if len(parts) else np.zeros(0, np.int64)
        rec[f] = flat.ctypes.data + offsets.astype(np.uint64) * np.dtype(dt).itemsize
    cap = 1 + max([0] + [int((b.kind == LEAF).sum()) for b in bvhs])  # each leaf once at most
    return rec, keep, cap
