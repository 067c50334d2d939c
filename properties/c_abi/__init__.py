"""A C implementation of the short-stack traversal, plugged in through ctypes: the worked
example of ``docs/byo-traversal.md`` for anyone with a C, C++ or CUDA model.

``short_stack.c`` (beside this file) reads the arrays of :mod:`properties.protocol` straight
from numpy's buffers; :class:`CTraversal` compiles it (``cc``, or ``$CC``) into a temporary
folder when made, and answers :meth:`properties.Traversal.trace` by one call of its
``trace()``. Check it with ``trail check --impl properties.c_abi:CTraversal``.

It declares what it implements and how to judge it: culling "none" and "distance" (not
"parent"), every query kind, ``compare = "prim"`` with ``t_tolerance = 1e-5`` (float32
arithmetic of its own: Moller-Trumbore, so not watertight: ``watertight = False``).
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
    watertight = False

    CULL = {"none": 0, "distance": 1}
    QUERY = {"closest": 0, "any": 1, "all": 2}

    def __init__(self, library=None):
        self.library = pathlib.Path(library) if library is not None else build()
        self.lib = ctypes.CDLL(str(self.library))
        self.lib.trace.restype = ctypes.c_int
        self.lib.trace.argtypes = [ctypes.POINTER(BVH), ctypes.c_int32, _f32, _f32, _f32, _f32,
                                   ctypes.c_int32, ctypes.c_int32, ctypes.c_int32, ctypes.POINTER(Out)]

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
