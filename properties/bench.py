"""Throughput and accuracy benchmark: R(k), F, F+cull, Embree and brute force on the same rays.

>>> result = properties.bench.run_bench("bunny", rays=2**16, ks=(0, 5))   # dict, also written as JSON
$ python -m properties.bench bunny --rays 65536 --ks 0,5                  # the same from a shell

One run builds one ``width``-wide BVH over one mesh and, for each ray kind, makes one ray set
(``camera``: jittered primaries; ``diffuse``: cosine-weighted secondaries leaving the surface;
``shadow``: surface points toward the default point light, tmax at the light) and times every
configuration on exactly those rays:

====================  =====================================================================
``R(k)``              :func:`trail.closest_hit` with ``stack_size=k`` (shadow: :func:`trail.any_hit`)
``R(K)+distance``     distance-culled short stack, K = 5 if 5 is in ``ks`` else max(ks) (closest only)
``R(K)+parent``       parent-culling variant (closest only)
``R(K)+MT``           R(K) with the Moller-Trumbore triangle test (an accuracy option; closest only)
``R(K)+compressed``   R(K) over :func:`trail.compress`'s 8-bit child boxes (closest only)
``R(K) lockstep``     R(K) with ``lanes=0`` in calls of 4096 rays: the baseline before lanes
``F lockstep``        the same for F
``F``                 :func:`trail.closest_hit_full_stack` (shadow: ``any_hit(stack_size=None)``)
``F+cull``            F with distance culling of stack entries (closest only)
``embree``            Embree 4's own call as an embreex user makes it, one thread: closest hit
                      ``scene.run(o, d, output=1)`` (t, prim, u, v), shadow rays
                      ``scene.run(o, d, dists=tmax, query="OCCLUDED")``
``embree (oracle)``   the same rays through :class:`properties.oracle.Embree` (the harness's
                      wrapper: validation, float64 preparation, tmin shift, answer fix-up)
``brute``             :func:`trail.closest_hit_brute_force`, only for meshes of at most
                      ``brute_max_tris`` triangles and on ``brute_rays`` rays spread evenly
====================  =====================================================================

Timing. Rays are converted to float32 device arrays once, outside the timed region. Every
traversal is jit-compiled: the first call (compile + one run) is timed on its own and reported
as ``first_call_s`` (``compiled`` says whether it really compiled, from the jit cache size;
``compile_s`` = first call - best run), then ``repeats`` calls are timed with
``jax.block_until_ready`` and the best one gives ``rays_per_s``. ``cpu_per_wall`` is process
CPU time over wall time during the timed calls (about 1: one core busy). ``rays_per_cpu_s``
is the same rays over the best call's process CPU time: on a machine shared with other jobs,
where a call's wall time includes time the process waited for a core, it is the steadier
measure of the work (both are reported; ``ratios`` use wall time, ``cpu_ratios`` CPU time). Embree is timed the
same way (its first call also commits the scene); the threads that gained CPU time during its
timed calls are counted from /proc/self/task, which is how "single-threaded" is verified (embreex
traces rays one by one with rtcIntersect1/rtcOccluded1 on the calling thread).

What each timed region contains (also in every row's ``timed_region``, see :data:`TIMED`):

- trail rows: the public call as a user makes it (:func:`trail.closest_hit` and friends) on
  float32 device arrays made before the timed region: argument checks, the jitted traversal,
  the wait for its result;
- ``embree``: only embreex's ``scene.run`` on float32 C-contiguous [N, 3] origins and
  directions made before the timed region (tmin is 0 for every ray kind here, which is
  Embree's fixed tnear; closest hit: tfar left at embreex's default, ``output=1`` so that the
  call returns t, prim, u and v as trail does; shadow: a float32 copy of tmax as ``dists``,
  made inside the region because embreex may write to it, about 0.1% of the call);
- ``embree (oracle)``: :meth:`properties.oracle.Embree.closest_hit` / ``any_hit`` on the
  float64 rays, whose numpy preparation and fix-up are timed with Embree's call. Before
  trail.bench/2 this was the ``embree`` row; it is kept so the difference stays visible.
  The accuracy metrics use this wrapper's answers (same rays, same Embree).

Scenes. A mesh is seen from outside (the camera frames its bounding sphere), so some camera
rays miss; ``room`` (:func:`trail.scene.room`: 1,031,040 triangles of posed copies of the
embedded meshes in a closed room) is seen from inside (:func:`scene_rays`), where every ray
hits. Hits and misses apart: where some rays of a kind hit and some miss (by F's answer),
R(K), F and both Embree rows are also timed on each part alone, as the kinds ``camera hits`` and ``camera
misses`` (and so on; shadow rays: occluded or not), so that no ratio rides on cheap misses.

Lanes. All rays of a kind go to one call (``batch``, default "auto": all rays), which runs them
through ``lanes`` persistent lanes (:mod:`trail.lanes`: a finished lane takes the next waiting
ray, so the loop's iterations track the mean number of steps). The ``R(K) lockstep`` and
``F lockstep`` rows are the baseline before lanes, in the same run: calls of ``LOCKSTEP_BATCH``
(4096) rays with ``lanes=0``, where a vmapped ``while_loop`` runs until the slowest ray of the
call is done and every ray's state is updated at every iteration. A timed run dispatches every
batch back to back and waits once.

With ``stats`` each trail configuration is also run once with ``stats=True`` (untimed, a second
compile) to report mean/p99 steps, restarts, primitive tests and the loop iterations; for the
lockstep rows, ``lockstep_efficiency`` = iterations the rays needed / iterations their calls ran
is the fraction of the batched work that is useful.

Accuracy (``accuracy_rays`` > 0, closest-hit and shadow kinds). The reference is F with the
watertight test in float64, run by the same code under ``JAX_ENABLE_X64=1`` in a subprocess on
the same rays (``accuracy_rays`` of them, spread evenly: camera rays come row by row, so the
first ones would all miss) and the same triangles (vertices rounded to float32 first, as the float32 BVH
stores them, so only the arithmetic differs). Also run there: R(K) float64 watertight, R(K)
float64 Moller-Trumbore, and R(K) float32 watertight under x64 (whose zero edge functions are
recomputed in float64). Error metrics per configuration against the reference: the rate of
wrong primitives (duplicate triangles mapped to one id; a hit/miss disagreement counts), the
hit/miss disagreement rate, and the t error in float32 ulps of the reference t over rays where
both hit (mean, median, p99, max). Shadow rays: the occlusion disagreement rate.
:func:`plot_speed_vs_error` turns rows of (name, rays/s, metrics) into the speed-against-error
plot.

Outputs under ``out_dir``: ``bench-<mesh>-w<width>.json`` (every number, plus machine, device
and version information), ``...-rays_per_s.png`` and ``...-speed_vs_error.png``; the table is
printed. Ratios (``R(5)/embree``, ``R(5)/F``, ...) are computed pair by pair within the run.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import importlib.metadata
import json
import os
import pathlib
import platform
import resource
import subprocess
import sys
import tempfile
import time
from typing import Callable, Optional, Sequence

import numpy as np

KINDS = ("camera", "diffuse", "shadow")
CLOSEST_KINDS = ("camera", "diffuse")
DEFAULT_KS = (0, 1, 2, 5, 8)
DEFAULT_RAYS = 2 ** 20
DEFAULT_BRUTE_MAX_TRIS = 10_000
DEFAULT_BRUTE_RAYS = 2 ** 13
BRUTE_BATCH = 2 ** 11
DEFAULT_ACCURACY_RAYS = 2 ** 16
DEFAULT_OUT_DIR = "out/bench"
LOCKSTEP_BATCH = 2 ** 12
SCHEMA = "trail.bench/2"  # 2: "embree" times embreex's own call; the wrapper has its own row

# keys every JSON result has (the smoke test checks them)
RESULT_KEYS = ("schema", "mesh", "bvh", "embree", "params", "machine", "kinds", "accuracy",
               "elapsed_s", "files")
ROW_KEYS = ("rays", "rays_per_s", "best_s", "times_s", "first_call_s", "compile_s", "compiled",
            "cpu_per_wall", "rays_per_cpu_s", "timed_region")
EMBREE, EMBREE_ORACLE = "embree", "embree (oracle)"
TIMED = {
    "trail": "the public trail call (argument checks, jitted traversal, block_until_ready) on "
             "float32 device arrays made before the timed region",
    "brute": "trail.closest_hit_brute_force in calls of BRUTE_BATCH rays on float32 device "
             "arrays made before the timed region, then block_until_ready",
    EMBREE: "embreex scene.run only, on float32 C-contiguous [N, 3] origins/directions made "
            "before the timed region (tmin 0 = Embree's tnear); closest: "
            "scene.run(o, d, output=1) (t, prim, u, v); shadow: "
            "scene.run(o, d, dists=tmax.copy(), query='OCCLUDED')",
    EMBREE_ORACLE: "properties.oracle.Embree.closest_hit / any_hit on the float64 rays: "
                   "validation, float32 conversion, tmin shift, Embree's call, answer fix-up",
}


# ----------------------------------------------------------------------------- machine

def _read(path):
    try:
        return pathlib.Path(path).read_text()
    except OSError:
        return ""


def _version(dist):
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def cpu_model() -> Optional[str]:
    for line in _read("/proc/cpuinfo").splitlines():
        if line.lower().startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or None


def machine_info() -> dict:
    """Machine, device and version information recorded with every result."""
    import jax

    devices = jax.devices()
    mem = None
    for line in _read("/proc/meminfo").splitlines():
        if line.startswith("MemTotal:"):
            mem = int(line.split()[1]) * 1024
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    return {
        "hostname": platform.node(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "memory_bytes": mem,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in devices],
        "device_kind": [getattr(d, "device_kind", None) for d in devices],
        "device_platform": [d.platform for d in devices],
        "jax_enable_x64": bool(jax.config.jax_enable_x64),
        "versions": {name: _version(name) for name in
                     ("jax", "jaxlib", "jax-cuda12-plugin", "numpy", "embreex", "trimesh",
                      "matplotlib")},
        "env": {k: os.environ.get(k) for k in ("XLA_FLAGS", "JAX_PLATFORMS", "JAX_ENABLE_X64",
                                               "OMP_NUM_THREADS", "CUDA_VISIBLE_DEVICES")},
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


# ----------------------------------------------------------------------------- rays

@dataclasses.dataclass
class RaySet:
    """One ray kind: float64 numpy arrays as generated (tmax None: +inf)."""

    kind: str
    origins: np.ndarray
    directions: np.ndarray
    tmax: Optional[np.ndarray]

    @property
    def query(self) -> str:
        return "any" if self.kind == "shadow" else "closest"

    def __len__(self):
        return len(self.origins)

    def take(self, idx) -> "RaySet":
        return RaySet(self.kind, self.origins[idx], self.directions[idx],
                      None if self.tmax is None else self.tmax[idx])


def subset_indices(rays: int, n: int) -> np.ndarray:
    """``n`` ray indices spread evenly over ``rays`` (every (rays // n)-th ray). Camera rays are
    generated row by row, so the first n rays would all lie in the top rows of the image."""
    n = min(int(n), int(rays))
    return (np.arange(n, dtype=np.int64) * (rays // n)) if n > 0 else np.zeros(0, np.int64)


def scene_rays(name) -> dict:
    """Keyword arguments of each ray kind's generator for the scene named ``name`` ({} for a
    mesh seen from outside, the default). The built ``room`` (:func:`trail.scene.room`) is seen
    from inside: the camera at ``ROOM_EYE`` looking along ``ROOM_LOOK``, diffuse rays leaving
    the surfaces' front side (the walls face inward), shadow rays toward ``ROOM_LIGHT``; in
    that closed room every ray of every kind hits something (shadow rays: most are lit)."""
    from trail import scene

    if isinstance(name, str) and name.lower() == "room":
        return {"camera": {"eye": scene.ROOM_EYE, "look": scene.ROOM_LOOK,
                           "fov": scene.ROOM_FOV_DEGREES},
                "diffuse": {"side": "front"},
                "shadow": {"light": np.asarray(scene.ROOM_LIGHT, np.float64)}}
    return {}


def make_rays(vertices, faces, kind: str, n: int, *, seed: int = 0, scene=None) -> RaySet:
    """``n`` rays of ``kind`` (one of :data:`KINDS`) for the mesh, deterministic given ``seed``;
    ``scene``: the scene's name, for the rays of a scene seen from inside (:func:`scene_rays`:
    ``"room"``), else the default ones."""
    from . import rays

    kw = scene_rays(scene).get(kind, {})
    if kind == "camera":
        o, d = rays.camera_rays(vertices, n, seed=seed, **kw)
        return RaySet(kind, o, d, None)
    if kind == "diffuse":
        o, d = rays.surface_rays(vertices, faces, n, seed=seed, **kw)
        return RaySet(kind, o, d, None)
    if kind == "shadow":
        o, d, tmax = rays.shadow_rays(vertices, faces, n, seed=seed, **kw)
        return RaySet(kind, o, d, tmax)
    raise ValueError(f"kind={kind!r} is not one of {KINDS}")


def canonical_prims(faces) -> np.ndarray:
    """[F] id per face such that duplicate triangles (same three vertices) share one id; -1
    maps to -1 (use ``canon[prim]`` after ``np.where(prim < 0, ...)``, see :func:`canon_of`)."""
    f = np.sort(np.asarray(faces), axis=1)
    _, first, inverse = np.unique(f, axis=0, return_index=True, return_inverse=True)
    return first[inverse.reshape(-1)].astype(np.int64)


def canon_of(prim, canon):
    prim = np.asarray(prim)
    return np.where(prim >= 0, canon[np.clip(prim, 0, len(canon) - 1)], -1)


# ----------------------------------------------------------------------------- timing

def _cpu_s():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _thread_ticks() -> dict:
    """CPU clock ticks (user + system) per thread of this process, from /proc/self/task."""
    out = {}
    base = pathlib.Path("/proc/self/task")
    if not base.is_dir():
        return out
    for task in base.iterdir():
        stat = _read(task / "stat")
        if stat:
            fields = stat.rsplit(")", 1)[-1].split()
            out[task.name] = int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15)
    return out


def time_calls(fn: Callable, *, repeats: int = 3, n_rays: int, block=None,
               cache_size: Optional[Callable[[], int]] = None, threads: bool = False) -> tuple:
    """Time ``fn()``: the first call alone, then ``repeats`` calls; best of them gives rays/s.

    ``block(result)`` waits for the result (``jax.block_until_ready`` for trail). Returns
    (row dict, result of the last call)."""
    block = block or (lambda r: r)
    before = cache_size() if cache_size else None
    t0 = time.perf_counter()
    out = block(fn())
    first = time.perf_counter() - t0
    compiled = (cache_size() > before) if cache_size else None
    times, cpus = [], []
    cpu0 = _cpu_s()
    ticks0 = _thread_ticks() if threads else {}
    for _ in range(max(1, repeats)):
        c0 = time.process_time()
        t0 = time.perf_counter()
        out = block(fn())
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    cpu = _cpu_s() - cpu0
    best = min(times)
    best_cpu = min(cpus)
    row = {
        "rays": int(n_rays),
        "rays_per_s": n_rays / best if best > 0 else float("inf"),
        "best_s": best,
        "times_s": times,
        "first_call_s": first,
        "compile_s": max(0.0, first - best) if compiled is not False else 0.0,
        "compiled": compiled,
        "cpu_per_wall": cpu / sum(times) if sum(times) > 0 else None,
        "cpu_times_s": cpus,
        "rays_per_cpu_s": n_rays / best_cpu if best_cpu > 0 else float("inf"),
    }
    if threads:
        ticks1 = _thread_ticks()
        hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        gained = {tid: ticks1[tid] - ticks0.get(tid, 0) for tid in ticks1}
        busy = {tid: g for tid, g in gained.items() if g > 0}
        main = str(_gettid())
        row["threads"] = {
            "busy_threads": sum(1 for g in busy.values() if g >= 2),
            "main_thread_cpu_s": gained.get(main, 0) / hz,
            "other_threads_cpu_s": sum(g for t, g in busy.items() if t != main) / hz,
            "total_threads": len(ticks1),
        }
    return row, out


def _gettid():
    try:
        return os.gettid()
    except AttributeError:  # pragma: no cover
        return os.getpid()


# ----------------------------------------------------------------------------- configurations

@dataclasses.dataclass(frozen=True)
class Config:
    """One timed configuration. ``kind``: "trail", "embree" or "brute"; for trail ones,
    ``algorithm`` "R" or "F", ``k``, ``cull`` and ``intersector``."""

    name: str
    kind: str
    algorithm: str = ""
    k: Optional[int] = None
    cull: str = "none"
    intersector: str = "watertight"
    lockstep: bool = False  # lanes=0, LOCKSTEP_BATCH rays per call: the baseline before lanes
    compressed: bool = False  # the quantized node format (trail.compress)


def configurations(ks: Sequence[int], query: str, *, brute: bool, variants: bool = True) -> list:
    """The configurations run for one ray kind (see the module docstring); ``variants``: also
    R(K)+distance, R(K)+parent and R(K)+MT."""
    ks = list(ks)
    big = 5 if 5 in ks else max(ks)
    out = [Config(f"R({k})", "trail", "R", k) for k in ks]
    out.append(Config(f"R({big}) lockstep", "trail", "R", big, lockstep=True))
    if query == "closest" and variants:
        out += [Config(f"R({big})+distance", "trail", "R", big, "distance"),
                Config(f"R({big})+parent", "trail", "R", big, "parent"),
                Config(f"R({big})+MT", "trail", "R", big, "none", "moller-trumbore"),
                Config(f"R({big})+compressed", "trail", "R", big, compressed=True)]
    out.append(Config("F", "trail", "F"))
    out.append(Config("F lockstep", "trail", "F", lockstep=True))
    if query == "closest":
        out.append(Config("F+cull", "trail", "F", cull="full"))
    out.append(Config(EMBREE, "embree"))
    out.append(Config(EMBREE_ORACLE, "embree"))
    if brute and query == "closest":
        out.append(Config("brute", "brute"))
    return out


def resolve_batch(batch, rays: int) -> int:
    """Rays per traversal call: ``"auto"``, ``None`` or 0 is all rays in one call (the lanes
    of :func:`trail.lanes.run_pool` batch inside it)."""
    if batch == "auto":
        batch = 0  # the lanes of trail.lanes.run_pool do the batching inside one call
    if batch is None or int(batch) <= 0:
        return rays
    return min(int(batch), rays)


def split_rays(o, d, tmax, size: int) -> list:
    """(o, d, tmax) cut into consecutive calls of ``size`` rays (tmax may be None)."""
    return [(o[i:i + size], d[i:i + size], None if tmax is None else tmax[i:i + size])
            for i in range(0, o.shape[0], size)]


def embree_call(embree, rs: RaySet) -> Callable:
    """Embree's own call on ``rs`` as an embreex user makes it (the ``embree`` row): every array
    is made here, before the timed region; the returned function is only ``scene.run``.

    The bench's rays all start at tmin = 0, Embree's fixed tnear (a ray set with another tmin
    would need the oracle's origin shift, which is not a plain call). Closest hit: tfar is
    embreex's default and ``output=1`` returns t, prim, u, v (and Ng, geomID). Shadow rays:
    the occlusion query with tmax as ``dists``, copied inside the call because embreex may
    write its distances there."""
    scene = embree.scene
    o = np.ascontiguousarray(rs.origins, dtype=np.float32)
    d = np.ascontiguousarray(rs.directions, dtype=np.float32)
    if rs.query == "any":
        tfar = np.ascontiguousarray(np.inf if rs.tmax is None else rs.tmax, dtype=np.float32)
        tfar = np.broadcast_to(tfar, (len(o),)).copy()
        return lambda: scene.run(o, d, dists=tfar.copy(), query="OCCLUDED")
    if rs.tmax is not None:
        tfar = np.ascontiguousarray(rs.tmax, dtype=np.float32)
        return lambda: scene.run(o, d, dists=tfar.copy(), output=1)
    return lambda: scene.run(o, d, output=1)


def batched_call(cfg: Config, bvh, chunks, query: str, *, stats: bool = False, lanes=None):
    """``trail_call`` on each (o, d, tmax) of ``chunks``; returns the list of Hits."""
    return [trail_call(cfg, bvh, o, d, tmax, query, stats=stats, lanes=lanes) for o, d, tmax in chunks]


def concat_hits(hits):
    """(t, prim, stats or None) of a list of Hits, concatenated in numpy."""
    from trail.visit import Stats

    t = np.concatenate([np.asarray(h.t) for h in hits])
    prim = np.concatenate([np.asarray(h.prim) for h in hits])
    st = None
    if hits[0].stats is not None:
        st = Stats(*(np.concatenate([np.asarray(getattr(h.stats, f)).reshape(-1) for h in hits])
                     for f in Stats._fields))
    return t, prim, st


def trail_call(cfg: Config, bvh, o, d, tmax, query: str, *, stats: bool = False, lanes=None):
    """The trail API call for ``cfg`` on prepared rays (returns a :class:`trail.Hit`);
    ``lanes`` as for :func:`trail.closest_hit` (a lockstep configuration always uses 0)."""
    from trail import api

    lanes = 0 if cfg.lockstep else lanes
    if query == "any":
        k = None if cfg.algorithm == "F" else cfg.k
        return api.any_hit(bvh, o, d, stack_size=k, tmax=tmax, intersector=cfg.intersector,
                           stats=stats, lanes=lanes)
    if cfg.algorithm == "F":
        return api.closest_hit_full_stack(bvh, o, d, cull=cfg.cull == "full", tmax=tmax,
                                          intersector=cfg.intersector, stats=stats, lanes=lanes)
    return api.closest_hit(bvh, o, d, stack_size=cfg.k, cull=cfg.cull, tmax=tmax,
                           intersector=cfg.intersector, stats=stats, lanes=lanes)


def summarize_stats(stats, batch: Optional[int] = None) -> dict:
    """Mean / p99 / max of the per-ray counters of a ``stats=True`` call (or of the
    concatenated calls of consecutive batches of ``batch`` rays).

    ``lockstep_efficiency``: loop iterations the rays needed over the iterations their calls
    ran (each call runs as many as its slowest ray)."""
    out = {}
    for field in ("steps", "leaves", "prim_tests", "restarts", "max_stack", "iterations"):
        x = np.asarray(getattr(stats, field), np.float64).reshape(-1)
        out[field] = {"mean": float(x.mean()), "p99": float(np.percentile(x, 99)),
                      "max": float(x.max())}
    if batch:
        it = np.asarray(stats.iterations, np.float64).reshape(-1)
        b = int(batch)
        ran = sum(float(it[i:i + b].max()) * len(it[i:i + b]) for i in range(0, len(it), b))
        out["lockstep_efficiency"] = float(it.sum()) / ran if ran > 0 else 1.0
    out["exhausted"] = int(np.asarray(stats.exhausted).sum())
    return out


# ----------------------------------------------------------------------------- accuracy

def error_metrics(t, prim, ref_t, ref_prim, canon) -> dict:
    """Errors of (t, prim) against the reference (ref_t, ref_prim), per ray arrays (prim -1 and
    t inf on a miss). Primitives are compared through ``canon`` (duplicate triangles share an
    id); t errors are in float32 ulps of the reference t, over rays where both hit."""
    t = np.asarray(t, np.float64)
    ref_t = np.asarray(ref_t, np.float64)
    p, rp = canon_of(prim, canon), canon_of(ref_prim, canon)
    n = max(1, len(p))
    hit, ref_hit = p >= 0, rp >= 0
    both = hit & ref_hit
    ulp = np.spacing(np.abs(ref_t[both]).astype(np.float32)).astype(np.float64)
    err = np.abs(t[both] - ref_t[both]) / np.where(ulp > 0, ulp, np.finfo(np.float32).tiny)
    stat = (lambda f: float(f(err)) if err.size else 0.0)
    return {
        "rays": int(len(p)),
        "wrong_prim_rate": float(np.sum(p != rp)) / n,
        "wrong_prim": int(np.sum(p != rp)),
        "hit_miss_rate": float(np.sum(hit != ref_hit)) / n,
        "t_ulps_mean": stat(np.mean),
        "t_ulps_p50": stat(np.median),
        "t_ulps_p99": stat(lambda e: np.percentile(e, 99)),
        "t_ulps_max": stat(np.max),
        "t_exact_rate": float(np.mean(err == 0)) if err.size else 1.0,
    }


def occlusion_metrics(occluded, ref_occluded) -> dict:
    a, b = np.asarray(occluded, bool), np.asarray(ref_occluded, bool)
    n = max(1, len(a))
    return {"rays": int(len(a)), "wrong_prim_rate": float(np.sum(a != b)) / n,
            "hit_miss_rate": float(np.sum(a != b)) / n, "wrong_occlusion": int(np.sum(a != b))}


_X64_SCRIPT = "import sys, properties.bench as b; b._x64_worker(sys.argv[1], sys.argv[2])"


def float64_reference(vertices, faces, raysets, *, width: int, k: int, repeats: int = 3,
                      batch: int = 0, timeout: float = 3600.0) -> dict:
    """Run the float64 reference and the x64 accuracy options in a subprocess
    (``python -c`` with ``JAX_ENABLE_X64=1``) on ``raysets`` (list of :class:`RaySet`).

    Triangles and rays are rounded to float32 first, so that the reference sees the float32
    pipeline's inputs exactly. Returns {kind: {name: {"t", "prim", "timing"}}}."""
    v32 = np.asarray(vertices, np.float32).astype(np.float64)
    with tempfile.TemporaryDirectory(prefix="trail-x64-") as tmp:
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        arrays = {"vertices": v32, "faces": np.asarray(faces, np.int64),
                  "width": np.asarray(width), "k": np.asarray(k), "repeats": np.asarray(repeats),
                  "batch": np.asarray(int(batch or 0)),
                  "kinds": np.asarray([r.kind for r in raysets])}
        for r in raysets:
            arrays[f"{r.kind}/o"] = r.origins.astype(np.float32).astype(np.float64)
            arrays[f"{r.kind}/d"] = r.directions.astype(np.float32).astype(np.float64)
            if r.tmax is not None:
                arrays[f"{r.kind}/tmax"] = r.tmax.astype(np.float32).astype(np.float64)
        np.savez(src, **arrays)
        env = dict(os.environ, JAX_ENABLE_X64="1")
        root = str(pathlib.Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        proc = subprocess.run([sys.executable, "-c", _X64_SCRIPT, src, dst], env=env,
                              capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise RuntimeError(f"float64 reference subprocess failed (rc={proc.returncode}):\n"
                               f"{proc.stderr[-4000:]}")
        data = np.load(dst, allow_pickle=False)
        meta = json.loads(str(data["meta"]))
        out = {}
        for kind, rows in meta.items():
            out[kind] = {name: {"t": data[f"{kind}/{name}/t"], "prim": data[f"{kind}/{name}/prim"],
                                "timing": timing} for name, timing in rows.items()}
        return out


X64_REFERENCE = "F f64 watertight"


def _x64_worker(src: str, dst: str) -> None:
    """Body of the x64 subprocess (see :func:`float64_reference`)."""
    import jax
    import jax.numpy as jnp

    if not jax.config.jax_enable_x64:
        raise RuntimeError("the float64 reference must run with JAX_ENABLE_X64=1")
    from trail import api
    from trail.build import build as build_bvh

    a = np.load(src, allow_pickle=False)
    width, k, repeats, batch = int(a["width"]), int(a["k"]), int(a["repeats"]), int(a["batch"])
    v, f = a["vertices"], a["faces"]
    bvh64 = build_bvh(v, f, width=width, dtype=np.float64)
    bvh32 = build_bvh(v, f, width=width, dtype=np.float32)
    meta, arrays = {}, {}
    for kind in [str(x) for x in a["kinds"]]:
        tmax_np = a[f"{kind}/tmax"] if f"{kind}/tmax" in a else None
        rows = {}
        if kind == "shadow":
            variants = [(X64_REFERENCE, bvh64, None, "watertight"),
                        (f"R({k}) f64 watertight", bvh64, k, "watertight"),
                        (f"R({k}) f32 watertight (x64 edges)", bvh32, k, "watertight")]
        else:
            variants = [(X64_REFERENCE, bvh64, None, "watertight"),
                        (f"R({k}) f64 watertight", bvh64, k, "watertight"),
                        (f"R({k}) f64 MT", bvh64, k, "moller-trumbore"),
                        (f"R({k}) f32 watertight (x64 edges)", bvh32, k, "watertight")]
        for name, bvh, kk, isect in variants:
            dt = bvh.tri.dtype
            o = jnp.asarray(a[f"{kind}/o"], dt)
            d = jnp.asarray(a[f"{kind}/d"], dt)
            tmax = None if tmax_np is None else jnp.asarray(tmax_np, dt)
            n = o.shape[0]
            b = n if batch <= 0 else min(batch, n)
            chunks = split_rays(o, d, tmax, b)

            def one(bvh, o, d, tmax, kk=kk, isect=isect):
                if kind == "shadow":
                    return api.any_hit(bvh, o, d, stack_size=kk, tmax=tmax, intersector=isect)
                if kk is None:
                    return api.closest_hit_full_stack(bvh, o, d, tmax=tmax, intersector=isect)
                return api.closest_hit(bvh, o, d, stack_size=kk, tmax=tmax, intersector=isect)

            fn = (lambda bvh=bvh, chunks=chunks, one=one: [one(bvh, *c) for c in chunks])
            row, hits = time_calls(fn, repeats=repeats, n_rays=n, block=jax.block_until_ready,
                                   cache_size=api._trace._cache_size)
            rows[name] = row
            t, prim, _ = concat_hits(hits)
            arrays[f"{kind}/{name}/t"] = np.asarray(t, np.float64)
            arrays[f"{kind}/{name}/prim"] = np.asarray(prim, np.int64)
        meta[kind] = rows
    np.savez(dst, meta=np.asarray(json.dumps(meta)), **arrays)


# ----------------------------------------------------------------------------- the run

def _load_mesh(mesh):
    from trail import scene

    if mesh is None:
        mesh = scene.DEFAULT_SCENE
    if isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        v, f = mesh
        return "mesh", None, np.asarray(v, np.float64), np.asarray(f, np.int32)
    if isinstance(mesh, str) and mesh.lower() in scene.BUILT:
        v, f = scene.load(mesh)
        return mesh.lower(), None, v, f
    path = scene.scene_path(mesh)
    v, f = scene.load(mesh)
    name = str(mesh) if isinstance(mesh, str) and str(mesh).lower() in scene.SCENES else path.stem
    return name, str(path), v, f


def _log(verbose, *msg):
    if verbose:
        print(*msg, flush=True)


def run_bench(mesh=None, *, rays: int = DEFAULT_RAYS, width: int = 6,
              ks: Sequence[int] = DEFAULT_KS, kinds: Sequence[str] = KINDS,
              brute_max_tris: int = DEFAULT_BRUTE_MAX_TRIS, brute_rays: int = DEFAULT_BRUTE_RAYS,
              repeats: int = 3, stats: bool = True, accuracy_rays: int = DEFAULT_ACCURACY_RAYS,
              variants: bool = True, batch="auto", lanes: Optional[int] = None,
              out_dir=DEFAULT_OUT_DIR, plots: bool = True, seed: int = 0,
              verbose: bool = True, split: bool = True) -> dict:
    """Benchmark every configuration on the same rays; returns the result dict and writes it.

    Args:
      mesh: None (the embedded bunny), an embedded scene name, a built one (``"room"``:
        :func:`trail.scene.room`, seen from inside, :func:`scene_rays`), a mesh file path, or a
        ``(vertices, faces)`` pair.
      rays: rays per kind. width: BVH width. ks: short-stack sizes of R(k).
      kinds: ray kinds, a subset of :data:`KINDS`.
      brute_max_tris: brute force only for meshes with at most this many triangles, on the
        ``brute_rays`` rays spread evenly over the set (in batches of ``BRUTE_BATCH``).
      repeats: timed calls per configuration after the first (best one counts).
      stats: also run each trail configuration once with ``stats=True`` (untimed).
      accuracy_rays: rays (spread evenly over each kind's set, :func:`subset_indices`) for the
        error metrics against the float64 reference subprocess; 0 skips it.
      variants: also time R(K)+distance, R(K)+parent and R(K)+MT (closest-hit kinds).
      batch: rays per traversal call (see :func:`resolve_batch`; "auto", 0 or None: all rays
        in one call, batched inside by ``lanes``). A timed run is every batch, dispatched back
        to back, then one wait.
      lanes: rays in flight per call (:func:`trail.closest_hit`'s ``lanes``; None: its
        default). The ``lockstep`` rows always run lanes=0 on ``LOCKSTEP_BATCH`` rays per call:
        the baseline before persistent lanes, measured in the same run.
      out_dir: where JSON and PNG files go (None: write nothing).
      plots: write the PNG plots. seed: ray seed. verbose: print progress and the table.
      split: where some rays of a kind hit and some miss (by F's answer), also time R(K), F
        and both Embree rows on each part alone, as the kinds "<kind> hits" and
        "<kind> misses" (shadow rays: occluded or not), so that no figure rides on misses.
    """
    import jax
    import jax.numpy as jnp

    from trail import api
    from trail.build import build as build_bvh

    kinds = tuple(kinds)
    for kind in kinds:
        if kind not in KINDS:
            raise ValueError(f"kinds contains {kind!r}, not one of {KINDS}")
    ks = tuple(int(k) for k in ks)
    if not ks:
        raise ValueError("ks=() must name at least one stack size")
    if isinstance(rays, bool) or int(rays) < 1:
        raise ValueError(f"rays={rays!r} must be a positive integer")
    rays = int(rays)
    t_start = time.perf_counter()
    name, path, v, f = _load_mesh(mesh)
    canon = canonical_prims(f)
    t0 = time.perf_counter()
    bvh = build_bvh(v, f, width=width)
    build_s = time.perf_counter() - t0
    from trail.compressed import compress, node_bytes

    cbvh = compress(bvh)
    t0 = time.perf_counter()
    try:
        from . import oracle

        embree, embree_error = oracle.Embree(v, f), None
    except ImportError as e:  # embreex not installed (e.g. on a GPU image): no Embree rows
        embree, embree_error = None, f"{type(e).__name__}: {e}"
    embree_init_s = time.perf_counter() - t0
    big = 5 if 5 in ks else max(ks)
    brute = len(f) <= brute_max_tris
    batch = resolve_batch(batch, rays)
    result = {
        "schema": SCHEMA,
        "mesh": {"name": name, "path": path, "triangles": int(len(f)), "vertices": int(len(v)),
                 "duplicate_triangles": int(len(f) - len(np.unique(canon)))},
        "bvh": {"width": bvh.width, "depth": bvh.depth, "nodes": bvh.num_nodes,
                "max_leaf": bvh.max_leaf, "trail_words": bvh.trail_words,
                "full_stack_size": bvh.full_stack_size, "build_s": build_s,
                "node_bytes": node_bytes(bvh), "compressed_node_bytes": cbvh.node_bytes(),
                "embree_init_s": embree_init_s},
        "embree": {"available": embree is not None, "error": embree_error},
        "params": {"rays": rays, "width": width, "ks": list(ks), "kinds": list(kinds),
                   "repeats": repeats, "stats": stats, "accuracy_rays": accuracy_rays,
                   "brute_max_tris": brute_max_tris, "brute_rays": brute_rays if brute else 0,
                   "seed": seed, "dtype": "float32", "accuracy_k": big, "variants": variants,
                   "batch": batch, "lanes": api._check_lanes(lanes),
                   "lockstep_batch": LOCKSTEP_BATCH, "split": split},
        "machine": machine_info(),
        "kinds": {},
        "accuracy": {},
        "files": {},
    }
    _log(verbose, f"[bench] {name}: {len(f)} triangles, width {width}, depth {bvh.depth}, "
                  f"{bvh.num_nodes} nodes; {rays} rays per kind; backend {jax.default_backend()} "
                  f"{jax.devices()}")
    accuracy_step = bool(accuracy_rays and accuracy_rays > 0)
    from .progress import Bar

    def plan_of(kind):  # the rows of a kind (the split's rows join the total when they come)
        return [c for c in configurations(ks, RaySet(kind, v[:0], v[:0], None).query, brute=brute,
                                          variants=variants)
                if not (c.kind == "embree" and embree is None)]

    bar = Bar(sum(len(plan_of(kind)) for kind in kinds) + accuracy_step, desc="trail bench",
              unit="rows", live=None if verbose else False)
    sink = RowSink(out_dir, result) if out_dir is not None else None

    def time_kind(label, rs, cfgs, extra):
        """Time ``cfgs`` on the ray set ``rs``; the rows go to result["kinds"][label] (and to the
        output files) as they come."""
        n = len(rs)
        dt = bvh.tri.dtype
        o, d = jnp.asarray(rs.origins, dt), jnp.asarray(rs.directions, dt)
        tmax = None if rs.tmax is None else jnp.asarray(rs.tmax, dt)
        jax.block_until_ready((o, d, tmax))
        chunks = split_rays(o, d, tmax, batch)
        lock_chunks = split_rays(o, d, tmax, LOCKSTEP_BATCH)
        jax.block_until_ready((chunks, lock_chunks))
        rows, out_hits = {}, {}
        result["kinds"][label] = {"rays": n, "query": rs.query, "rows": rows, **extra}  # as rows come
        for cfg in cfgs:
            if cfg.kind == "embree" and embree is None:
                continue
            if cfg.kind == "trail":
                ch = lock_chunks if cfg.lockstep else chunks
                tree = cbvh if cfg.compressed else bvh
                fn = (lambda c=cfg, ch=ch, tree=tree: batched_call(c, tree, ch, rs.query, lanes=lanes))
                row, hit = time_calls(fn, repeats=repeats, n_rays=n, block=jax.block_until_ready,
                                      cache_size=api._trace._cache_size)
                t, prim, _ = concat_hits(hit)
                if stats:
                    s = jax.block_until_ready(batched_call(cfg, tree, ch, rs.query, stats=True,
                                                           lanes=lanes))
                    row["stats"] = summarize_stats(concat_hits(s)[2], LOCKSTEP_BATCH if cfg.lockstep
                                                   else None)
            elif cfg.name == EMBREE:
                fn = embree_call(embree, rs)
                row, out = time_calls(fn, repeats=repeats, n_rays=n, threads=True)
                if rs.query == "any":
                    prim = np.where(np.asarray(out) != -1, 0, -1)
                    t = np.where(prim >= 0, 0.0, np.inf)
                else:
                    prim = np.asarray(out["primID"], np.int32)
                    t = np.where(prim >= 0, out["tfar"], np.inf).astype(np.float32)
            elif cfg.name == EMBREE_ORACLE:
                tm = np.inf if rs.tmax is None else rs.tmax
                if rs.query == "any":
                    fn = (lambda: embree.any_hit(rs.origins, rs.directions, tmax=tm))
                else:
                    fn = (lambda: embree.closest_hit(rs.origins, rs.directions, tmax=tm))
                row, hit = time_calls(fn, repeats=repeats, n_rays=n, threads=True)
                if rs.query == "any":
                    prim, t = np.where(hit, 0, -1), np.where(hit, 0.0, np.inf)
                else:
                    prim, t = hit.prim, hit.t
            else:  # brute force, on every (rays // brute_rays)-th ray, in batches
                nb = min(n, brute_rays)
                sub = jnp.asarray(subset_indices(n, nb))
                ob, db = o[sub], d[sub]

                def fn(ob=ob, db=db, nb=nb):
                    parts = [api.closest_hit_brute_force(bvh, ob[i:i + BRUTE_BATCH], db[i:i + BRUTE_BATCH])
                             for i in range(0, nb, BRUTE_BATCH)]
                    return jax.block_until_ready(parts)

                row, parts = time_calls(fn, repeats=repeats, n_rays=nb,
                                        cache_size=api._trace._cache_size)
                prim = np.concatenate([np.asarray(p.prim) for p in parts])
                t = np.concatenate([np.asarray(p.t) for p in parts])
                row["ray_indices"] = f"every {n // nb}-th ray"
            idx = subset_indices(n, len(prim)) if len(prim) < n else None
            out_hits[cfg.name] = (np.asarray(t), np.asarray(prim), idx)
            row["config"] = dataclasses.asdict(cfg)
            row["timed_region"] = TIMED.get(cfg.name, TIMED.get(cfg.kind))
            rows[cfg.name] = row
            bar.update(1, postfix=f"{label} {cfg.name}")
            if sink is not None:
                sink.add(label, cfg.name, row)
                sink.snapshot()
            if verbose:
                bar.line(f"[bench] {label:8s} {cfg.name:16s} {row['rays_per_s']:12.0f} rays/s  "
                         f"first call {row['first_call_s']:5.2f} s   [{bar.status()}]")
        _check_agreement(rows, out_hits, canon, rs.query)
        result["kinds"][label] = {"rays": n, "query": rs.query, "rows": rows,
                                  "hit_rate": float(np.mean(out_hits["F"][1] >= 0)),
                                  "ratios": ratios(rows, ks, big),
                                  "cpu_ratios": ratios(rows, ks, big, "rays_per_cpu_s"), **extra}
        return out_hits

    raysets, hits = {}, {}
    for kind in kinds:
        rs = make_rays(v, f, kind, rays, seed=seed, scene=name)
        raysets[kind] = rs
        hits[kind] = time_kind(kind, rs, plan_of(kind), {})
        if split:
            # the same rays cut by F's answer: no figure of the hit rays rides on cheap misses
            hit = canon_of(hits[kind]["F"][1], canon) >= 0
            if 0 < hit.sum() < len(hit):
                cfgs = [c for c in configurations(ks, rs.query, brute=False, variants=False)
                        if c.name in (f"R({big})", "F", EMBREE, EMBREE_ORACLE)
                        and not (c.kind == "embree" and embree is None)]
                bar.add_total(2 * len(cfgs))
                for part, mask in (("hits", hit), ("misses", ~hit)):
                    _log(verbose, f"[bench] {kind} {part}: {int(mask.sum())} of {rays} rays")
                    time_kind(f"{kind} {part}", rs.take(np.flatnonzero(mask)), cfgs,
                              {"subset_of": kind, "subset": part,
                               "subset_rule": "the rays on which F " + (
                                   "hits" if part == "hits" else "misses")
                               + (" (shadow: is occluded)" if rs.query == "any" else "")})
    if accuracy_step:
        result["accuracy"] = _accuracy(v, f, raysets, hits, result, canon, width=width, k=big,
                                       n=min(rays, int(accuracy_rays)), repeats=repeats,
                                       batch=batch, verbose=verbose)
        bar.update(1, postfix="accuracy")
    bar.close()
    result["elapsed_s"] = time.perf_counter() - t_start
    if hasattr(os, "getloadavg"):
        result["machine"]["load_average_end"] = list(os.getloadavg())
    if sink is not None:
        sink.close()
    if out_dir is not None:
        write_outputs(result, out_dir, plots=plots)
    _log(verbose, format_table(result))
    return result


def _check_agreement(rows, hits, canon, query):
    """Per configuration: rays whose (canonical) primitive differs from F's, and rays whose t
    differs from F's bit for bit (trail configurations share the arithmetic, so both should be 0
    for them; Embree's and the MT test's answers may differ)."""
    t_f, p_f, _ = hits["F"]
    for name, row in rows.items():
        t, p, idx = hits[name]
        tf, pf = (t_f, p_f) if idx is None else (t_f[idx], p_f[idx])
        pa, pb = canon_of(p, canon), canon_of(pf, canon)
        if query == "any":
            pa, pb = pa >= 0, pb >= 0
        row["differs_from_F"] = int(np.sum(pa != pb))
        if query == "closest":
            row["t_differs_from_F"] = int(np.sum(np.asarray(t, np.float64) != np.asarray(tf, np.float64)))


def ratios(rows: dict, ks, big: int, key: str = "rays_per_s") -> dict:
    """Speed ratios (rays/s of A / rays/s of B) between configurations of one kind (``key``:
    "rays_per_s", or "rays_per_cpu_s" for rays per CPU second)."""
    r = {name: row[key] for name, row in rows.items()}
    out = {}

    def add(a, b):
        if a in r and b in r and r[b] > 0:
            out[f"{a}/{b}"] = r[a] / r[b]

    for k in ks:
        add(f"R({k})", "embree")
        add(f"R({k})", "F")
    add("F", "embree")
    add("F+cull", "F")
    add("F+cull", "embree")
    add(f"R({big})", "F+cull")
    add(f"R({big})", f"R({big}) lockstep")
    add("F", "F lockstep")
    add(f"R({big}) lockstep", "embree")
    for v in ("distance", "parent", "MT", "compressed"):
        add(f"R({big})+{v}", f"R({big})")
    add("brute", "F")
    add("brute", "embree")
    add(EMBREE, EMBREE_ORACLE)  # what the wrapper's preparation costs on top of Embree's call
    return out


def _accuracy(v, f, raysets, hits, result, canon, *, width, k, n, repeats, batch, verbose) -> dict:
    """Error metrics of every configuration (and the x64 options) against the float64 reference."""
    rays = len(next(iter(raysets.values())))
    sel = subset_indices(rays, n)
    sets = [raysets[kind].take(sel) for kind in raysets]
    _log(verbose, f"[bench] float64 reference (x64 subprocess) on {n} rays per kind "
                  f"(every {rays // n}-th ray)")
    ref = float64_reference(v, f, sets, width=width, k=k, repeats=repeats, batch=batch)
    out = {}
    for kind, x64 in ref.items():
        query = raysets[kind].query
        rt, rp = x64[X64_REFERENCE]["t"], x64[X64_REFERENCE]["prim"]
        rows = []
        candidates = []
        for name, (t, p, idx) in hits[kind].items():
            if name == EMBREE_ORACLE:
                continue  # its answers are the "embree" row's below; its speed is not Embree's
            if name == EMBREE and EMBREE_ORACLE in hits[kind]:
                # the errors of the oracle wrapper's answers (tmin, validity and miss conventions
                # handled), at the speed of Embree's own call on the same rays
                t, p, idx = hits[kind][EMBREE_ORACLE]
            # positions (in the accuracy subset, and in the configuration's arrays) of the rays
            # both cover: all of the subset for a full run, the overlap for brute force
            ray_ids = np.arange(rays) if idx is None else idx
            _, at_ref, at_cfg = np.intersect1d(sel, ray_ids, assume_unique=True, return_indices=True)
            candidates.append((name, t[at_cfg], p[at_cfg], at_ref,
                               result["kinds"][kind]["rows"][name]["rays_per_s"], "float32"))
        candidates += [(name, x["t"], x["prim"], np.arange(len(sel)), x["timing"]["rays_per_s"], "x64")
                       for name, x in x64.items()]
        for name, t, p, at, rps, where in candidates:
            if len(at) == 0:
                continue
            if query == "any":
                err = occlusion_metrics(np.asarray(p) >= 0, rp[at] >= 0)
            else:
                err = error_metrics(t, p, rt[at], rp[at], canon)
            rows.append({"name": name, "rays_per_s": rps, "run": where, **err})
        out[kind] = {"rays": n, "ray_indices": f"every {rays // n}-th ray",
                     "reference": X64_REFERENCE + " (x64 subprocess)", "rows": rows,
                     "hit_rate": float(np.mean(rp >= 0)),
                     "x64_timing": {name: x["timing"] for name, x in x64.items()}}
    return out


# ----------------------------------------------------------------------------- output

def row_names(result: dict) -> list:
    """Every configuration name of a bench result, in first-seen order over its ray kinds."""
    names = []
    for kind in result["kinds"]:
        for name in result["kinds"][kind]["rows"]:
            if name not in names:
                names.append(name)
    return names


def format_table(result: dict) -> str:
    """The rays/s table (one column per ray kind) and the accuracy table, as markdown."""
    kinds = list(result["kinds"])
    names = row_names(result)
    m = result["mesh"]
    b = result["bvh"]
    lines = [f"### {m['name']} ({m['triangles']} triangles), width {b['width']}, depth {b['depth']}, "
             f"{result['params']['rays']} rays per kind, {result['machine']['jax_backend']} "
             f"({result['machine']['cpu_model']})", ""]
    head = ("| config | " + " | ".join(f"{k} rays/s | rays/CPU-s | steps" for k in kinds)
            + " | first call s |")
    lines += [head, "|---|" + "---:|---:|---:|" * len(kinds) + "---:|"]
    for name in names:
        cells, first = [], []
        for kind in kinds:
            row = result["kinds"][kind]["rows"].get(name)
            if row is None:
                cells += ["", "", ""]
                continue
            rps = f"{row['rays_per_s']:,.0f}"
            if row["rays"] != result["kinds"][kind]["rays"]:
                rps += f" ({row['rays']} rays)"
            steps = row.get("stats", {}).get("steps", {}).get("mean")
            cpu = row.get("rays_per_cpu_s")
            cells += [rps, "" if cpu is None else f"{cpu:,.0f}",
                      "" if steps is None else f"{steps:.2f}"]
            first.append(f"{row['first_call_s']:.1f}")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {'/'.join(first)} |")
    lines.append("")
    for kind in kinds:
        rat = result["kinds"][kind]["ratios"]
        lines.append(f"{kind} ratios: " + ", ".join(f"{k} {x:.3g}" for k, x in rat.items()))
        cpu = result["kinds"][kind].get("cpu_ratios", {})
        lines.append(f"{kind} CPU-time ratios: " + ", ".join(f"{k} {x:.3g}" for k, x in cpu.items()))
    for kind, acc in result.get("accuracy", {}).items():
        lines += ["", f"accuracy ({kind}, {acc['rays']} rays: {acc.get('ray_indices', '')}, "
                      f"hit rate {acc.get('hit_rate', float('nan')):.3f}; reference {acc['reference']}):", "",
                  "| config | run | rays/s | wrong prim | hit/miss | t ulps mean | p99 | max |",
                  "|---|---|---:|---:|---:|---:|---:|---:|"]
        def g(r, key):
            return f"{r[key]:.3g}" if key in r else "-"

        for r in acc["rows"]:
            lines.append(f"| {r['name']} | {r['run']} | {r['rays_per_s']:,.0f} | "
                         f"{r['wrong_prim_rate']:.2e} | {r['hit_miss_rate']:.2e} | "
                         f"{g(r, 't_ulps_mean')} | {g(r, 't_ulps_p99')} | {g(r, 't_ulps_max')} |")
    return "\n".join(lines)


def _json_default(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.bool_,)):
        return bool(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def output_stem(result: dict) -> str:
    return f"bench-{result['mesh']['name']}-w{result['bvh']['width']}"


CSV_COLUMNS = ("kind", "row", "rays", "rays_per_s", "rays_per_cpu_s", "best_s", "first_call_s",
               "compile_s")


class RowSink:
    """The rows of a run on disk as they come, so a stopped run keeps them: each row is appended
    to ``<stem>.csv`` (:data:`CSV_COLUMNS`, written and flushed row by row), and after each row
    ``<stem>.json`` is rewritten with everything so far and ``"complete": false`` (the finished
    run rewrites it with ``"complete": true``, ratios and accuracy included)."""

    def __init__(self, out_dir, result: dict):
        import csv

        self.out = pathlib.Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.result = result
        self.csv_path = self.out / f"{output_stem(result)}.csv"
        self._fh = open(self.csv_path, "w", newline="")
        self._csv = csv.writer(self._fh)
        self._csv.writerow(CSV_COLUMNS)
        self._fh.flush()
        result["files"]["csv"] = str(self.csv_path)

    def add(self, kind: str, name: str, row: dict):
        self._csv.writerow([kind, name] + [row.get(c) for c in CSV_COLUMNS[2:]])
        self._fh.flush()

    def snapshot(self):
        path = self.out / f"{output_stem(self.result)}.json"
        tmp = path.with_suffix(".json.part")
        with open(tmp, "w") as fh:
            json.dump({**self.result, "complete": False}, fh, indent=1, default=_json_default,
                      allow_nan=True)
        os.replace(tmp, path)  # a reader sees the old file or the new one, never half of one

    def close(self):
        self._fh.close()


def write_outputs(result: dict, out_dir, *, plots: bool = True) -> dict:
    """Write the JSON (and the PNG plots) of ``result`` under ``out_dir``; returns the paths."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = output_stem(result)
    files = {"json": str(out / f"{stem}.json")}
    if (out / f"{stem}.csv").exists():
        files["csv"] = str(out / f"{stem}.csv")
    if plots:
        files["rays_per_s_png"] = str(out / f"{stem}-rays_per_s.png")
        plot_rays_per_second(result, files["rays_per_s_png"])
        if result.get("accuracy"):
            files["speed_vs_error_png"] = str(out / f"{stem}-speed_vs_error.png")
            rows = {kind: [(r["name"], r["rays_per_s"], r) for r in acc["rows"]]
                    for kind, acc in result["accuracy"].items()}
            plot_speed_vs_error(rows, files["speed_vs_error_png"],
                                title=f"{result['mesh']['name']}, width {result['bvh']['width']}")
    result["files"] = files
    result["complete"] = True
    with open(files["json"], "w") as fh:
        json.dump(result, fh, indent=1, default=_json_default, allow_nan=True)
    return files


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_rays_per_second(result: dict, path) -> None:
    """Bars of rays/s per configuration, one group of bars per ray kind (log scale)."""
    plt = _pyplot()
    kinds = list(result["kinds"])
    names = row_names(result)
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(names) * max(1, len(kinds)) ** 0.5 + 3), 4.5))
    w = 0.8 / max(1, len(kinds))
    x = np.arange(len(names))
    for i, kind in enumerate(kinds):
        rows = result["kinds"][kind]["rows"]
        vals = [rows[n]["rays_per_s"] if n in rows else 0 for n in names]
        ax.bar(x + (i - (len(kinds) - 1) / 2) * w, vals, w, label=kind)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=35, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel("rays / s (best of %d)" % result["params"]["repeats"])
    m, b = result["mesh"], result["bvh"]
    ax.set_title(f"{m['name']} ({m['triangles']} tris), width {b['width']}, "
                 f"{result['params']['rays']} rays, {result['machine']['jax_backend']}")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_speed_vs_error(rows, path, *, metrics=("wrong_prim_rate", "t_ulps_p99"),
                        title: str = "") -> None:
    """Speed against error: ``rows`` is a list of (name, rays/s, {metric: value}) tuples, or a
    dict {group (ray kind): such a list}. One panel per metric, rays/s on x (log), the metric
    on y (symlog: zero errors stay visible); each point labelled with its name."""
    plt = _pyplot()
    groups = rows if isinstance(rows, dict) else {"": rows}
    fig, axes = plt.subplots(1, len(metrics), figsize=(6 * len(metrics), 4.8), squeeze=False)
    markers = "osd^v<>"
    for ax, metric in zip(axes[0], metrics):
        for gi, (group, items) in enumerate(groups.items()):
            pts = [(name, rps, err.get(metric)) for name, rps, err in items
                   if err.get(metric) is not None and rps and rps > 0]
            if not pts:
                continue
            ax.scatter([p[1] for p in pts], [p[2] for p in pts], marker=markers[gi % len(markers)],
                       label=group or None)
            for name, rps, e in pts:
                ax.annotate(name, (rps, e), fontsize=6, xytext=(3, 3), textcoords="offset points")
        ax.set_xscale("log")
        ax.set_yscale("symlog", linthresh=1e-6 if "rate" in metric else 1.0)
        ax.set_ylim(bottom=0)
        ax.set_xlabel("rays / s")
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        if len(groups) > 1:
            ax.legend()
    fig.suptitle(("speed against error " + title).strip())
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------------------- command line

def _int_list(text):
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers")


def _kind_list(text):
    kinds = tuple(x.strip() for x in text.split(",") if x.strip())
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise argparse.ArgumentTypeError(f"kinds={text!r}: each must be one of {KINDS}")
    return kinds


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of ``trail bench [MESH]`` (and ``python -m properties.bench``); a count
    out of its range (0 rays, 0 repeats ...) is a one-line usage error, exit 2."""
    from trail.cli import number

    parser.add_argument("mesh", nargs="?", default=None,
                        help="embedded scene name (bunny, fandisk, ...), room (1M triangles, "
                             "seen from inside), or mesh file; default bunny")
    parser.add_argument("--rays", type=number(int, least=1), default=DEFAULT_RAYS, help="rays per kind (default 2**20)")
    parser.add_argument("--width", type=number(int, least=2, most=16), default=6, help="BVH width (default 6)")
    parser.add_argument("--ks", type=_int_list, default=DEFAULT_KS,
                        help="short-stack sizes, comma-separated (default 0,1,2,5,8)")
    parser.add_argument("--kinds", type=_kind_list, default=KINDS,
                        help="ray kinds, comma-separated (default camera,diffuse,shadow)")
    parser.add_argument("--repeats", type=number(int, least=1), default=3, help="timed calls after the first (best counts)")
    parser.add_argument("--brute-max-tris", type=number(int, least=0), default=DEFAULT_BRUTE_MAX_TRIS,
                        help="run brute force only on meshes with at most this many triangles")
    parser.add_argument("--brute-rays", type=number(int, least=1), default=DEFAULT_BRUTE_RAYS,
                        help="rays (spread evenly over the ray set) for brute force")
    parser.add_argument("--accuracy-rays", type=number(int, least=0), default=DEFAULT_ACCURACY_RAYS,
                        help="rays for the error metrics against the float64 reference (0: skip)")
    parser.add_argument("--batch", type=number(int, least=0), default=None,
                        help="rays per traversal call (default 0: all rays in one call, batched "
                             "inside by --lanes)")
    parser.add_argument("--lanes", type=number(int, least=0), default=None,
                        help="rays in flight per call (default: trail's DEFAULT_LANES; 0: lockstep)")
    parser.add_argument("--no-stats", action="store_true", help="skip the untimed stats=True runs")
    parser.add_argument("--no-variants", action="store_true",
                        help="skip R(K)+distance, R(K)+parent and R(K)+MT")
    parser.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    parser.add_argument("--out-dir", default=DEFAULT_OUT_DIR, help="output folder (default out/bench)")
    parser.add_argument("--seed", type=int, default=0, help="ray seed")
    parser.add_argument("--no-split", action="store_true",
                        help="do not time the rays that hit and those that miss apart")
    parser.add_argument("--quiet", action="store_true", help="print only the table")
    return parser


def run_from_args(args: argparse.Namespace) -> int:
    result = run_bench(args.mesh, rays=args.rays, width=args.width, ks=args.ks, kinds=args.kinds,
                       brute_max_tris=args.brute_max_tris, brute_rays=args.brute_rays,
                       repeats=args.repeats, stats=not args.no_stats,
                       accuracy_rays=args.accuracy_rays, variants=not args.no_variants,
                       batch="auto" if args.batch is None else args.batch, lanes=args.lanes,
                       out_dir=args.out_dir,
                       plots=not args.no_plots, seed=args.seed, verbose=not args.quiet,
                       split=not args.no_split)
    if args.quiet:
        print(format_table(result))
    print(f"wrote {result['files'].get('json')}")
    return 0


def main(argv=None) -> int:
    from trail.cli import Parser

    parser = Parser(prog="trail bench", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
