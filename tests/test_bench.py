"""Smoke tests of the benchmark (properties.bench) and the overhead table (properties.overhead).

A small piece of an embedded mesh and a few hundred rays keep this fast; the checks are what
the outputs promise: the documented JSON keys with finite positive rays/s, answers that agree
with F, and the overhead table's theorem that R(k) with k at least F's deepest stack use never
restarts and takes exactly F's steps (overhead 0).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from trail import scene
from properties import bench, overhead

N_RAYS = 256


@pytest.fixture(scope="module")
def small_mesh():
    """The first 600 faces of fandisk, with the unused vertices dropped."""
    v, f = scene.load("fandisk")
    f = f[:600]
    used, inverse = np.unique(f, return_inverse=True)
    return v[used], inverse.reshape(f.shape).astype(np.int32)


@pytest.fixture(scope="module")
def bench_result(small_mesh, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    return bench.run_bench(small_mesh, rays=N_RAYS, width=6, ks=(0, 5), kinds=("camera", "shadow"),
                           brute_max_tris=10_000, brute_rays=128, repeats=2, stats=False,
                           accuracy_rays=0, variants=False, out_dir=out, plots=True,
                           verbose=False)


def test_bench_writes_json_with_documented_keys(bench_result):
    with open(bench_result["files"]["json"]) as fh:
        data = json.load(fh)
    for key in bench.RESULT_KEYS:
        assert key in data, key
    assert data["schema"] == bench.SCHEMA
    for key in ("jax_devices", "jax_backend", "cpu_model", "versions", "device_platform"):
        assert key in data["machine"], key
    for dist in ("jax", "numpy", "embreex"):
        assert data["machine"]["versions"][dist], dist
    # each kind, and its rays that hit and those that miss timed apart (the piece is open)
    assert set(data["kinds"]) == {"camera", "shadow", "camera hits", "camera misses",
                                  "shadow hits", "shadow misses"}
    camera = data["kinds"]["camera"]["rows"]
    assert {"R(0)", "R(5)", "F", "F+cull", "embree", "brute"} <= set(camera)
    assert {"R(0)", "R(5)", "F", "embree"} <= set(data["kinds"]["shadow"]["rows"])
    for kind, kr in data["kinds"].items():
        for name, row in kr["rows"].items():
            for key in bench.ROW_KEYS:
                assert key in row, (kind, name, key)
            assert math.isfinite(row["rays_per_s"]) and row["rays_per_s"] > 0, (kind, name, row)
            assert row["first_call_s"] > 0 and row["best_s"] > 0
        # the hits and the misses apart: R(5), F and Embree only
        for ratio in ("R(5)/embree", "R(5)/F", "F/embree") + (() if "subset_of" in kr else ("R(0)/F",)):
            assert ratio in kr["ratios"] and kr["ratios"][ratio] > 0, ratio
    assert camera["brute"]["rays"] == 128
    for kind in ("camera", "shadow"):
        whole, hit, miss = (data["kinds"][k] for k in (kind, f"{kind} hits", f"{kind} misses"))
        assert hit["rays"] + miss["rays"] == whole["rays"] == N_RAYS
        assert hit["hit_rate"] == 1.0 and miss["hit_rate"] == 0.0
        assert hit["subset_of"] == miss["subset_of"] == kind
        assert set(hit["rows"]) == set(miss["rows"]) == {"R(5)", "F", "embree", "embree (oracle)"}
        assert all(row["rays"] == hit["rays"] for row in hit["rows"].values())
    # the embree row times embreex's own call; the oracle wrapper is a row of its own
    for kind in ("camera", "shadow"):
        rows = data["kinds"][kind]["rows"]
        assert bench.EMBREE_ORACLE in rows, kind
        assert "scene.run" in rows["embree"]["timed_region"]
        assert rows[bench.EMBREE_ORACLE]["timed_region"] != rows["embree"]["timed_region"]
        assert rows["embree"]["threads"]["busy_threads"] <= 1, rows["embree"]["threads"]  # one core
    assert camera["R(0)"]["compiled"] is True


def test_bench_embree_rows_give_the_same_answers(bench_result):
    """Embree's own call and the oracle wrapper trace the same rays (tmin = 0): the same prims."""
    for kind, kr in bench_result["kinds"].items():
        rows = kr["rows"]
        assert rows["embree"]["differs_from_F"] == rows[bench.EMBREE_ORACLE]["differs_from_F"], kind


def test_bench_trail_configurations_agree_with_F(bench_result):
    for kind, kr in bench_result["kinds"].items():
        for name, row in kr["rows"].items():
            if not name.startswith("embree"):
                assert row["differs_from_F"] == 0, (kind, name)
            if kind == "camera" and not name.startswith("embree"):
                assert row["t_differs_from_F"] == 0, (kind, name)
    # the mesh is a piece of a surface: some camera rays hit it, some miss
    assert 0 < bench_result["kinds"]["camera"]["hit_rate"] < 1


def _hits_any(tri, o, d, eps=1e-9):
    """Whether each ray (o, d [n, 3]) hits any of the triangles tri [T, 3, 3] at t > 0, in
    float64 numpy (Moller-Trumbore with a small tolerance at the edges: a ray through the
    shared edge of two wall triangles counts as a hit)."""
    a, e1, e2 = tri[None, :, 0], tri[None, :, 1] - tri[None, :, 0], tri[None, :, 2] - tri[None, :, 0]
    dd = d[:, None, :]
    p = np.cross(dd, e2)
    det = np.sum(e1 * p, axis=-1)
    inv = 1.0 / np.where(np.abs(det) > 1e-12, det, np.inf)
    sv = o[:, None, :] - a
    u = np.sum(sv * p, axis=-1) * inv
    q = np.cross(sv, e1)
    w = np.sum(dd * q, axis=-1) * inv
    t = np.sum(e2 * q, axis=-1) * inv
    hit = (np.abs(det) > 1e-12) & (u >= -eps) & (w >= -eps) & (u + w <= 1 + eps) & (t > eps)
    return hit.any(axis=1)


def test_room_is_closed_deterministic_and_every_ray_hits():
    """The benchmark's room (trail.scene.room) seen from inside as the bench sees it: every
    camera and diffuse ray hits (Embree's answer: this is the scene's property, not trail's),
    rays from anywhere in the room's empty middle in any direction hit its walls (it is
    closed; without its ceiling they would not); over a million triangles, all inside the
    walls, and the same on every build."""
    from properties import oracle

    v, f = scene.load("room")
    assert len(f) >= 1_000_000 and f.max() < len(v)
    assert np.all(v >= 0) and np.all(v <= np.asarray(scene.ROOM_SIZE))
    embree = oracle.Embree(v, f)
    for kind in ("camera", "diffuse"):
        rs = bench.make_rays(v, f, kind, 4 * N_RAYS, seed=1, scene="room")
        assert np.all(embree.closest_hit(rs.origins, rs.directions).prim >= 0), kind
    # the camera looks from inside: its rays start at ROOM_EYE
    cam = bench.make_rays(v, f, "camera", 4, scene="room")
    np.testing.assert_array_equal(cam.origins, np.broadcast_to(scene.ROOM_EYE, (4, 3)))
    walls_v, walls_f = scene._walls(2.0)
    rng = np.random.default_rng(0)
    o = np.asarray(scene.ROOM_EYE) + rng.uniform(-1.9, 1.9, (N_RAYS, 3))
    d = rng.standard_normal((N_RAYS, 3))
    assert np.all(_hits_any(walls_v[walls_f], o, d))
    # without a wall there is a way out: the check above can fail
    open_f = walls_f[np.any(walls_v[walls_f][:, :, 1] < 8.0, axis=1)]  # no ceiling
    assert not np.all(_hits_any(walls_v[open_f], o, d))
    # a smaller room (for quick experiments) keeps to its cells too
    sv, sf = scene.room({"torus": 3, "fandisk": 3}, quad=2.0)
    assert len(sf) < len(f) and np.all(sv >= 0) and np.all(sv <= np.asarray(scene.ROOM_SIZE))
    # a fresh build, past the per-process cache
    again_v, again_f = scene._room.__wrapped__(tuple(sorted(scene.ROOM_COPIES.items())),
                                               scene.ROOM_WALL_QUAD)
    np.testing.assert_array_equal(v, again_v)
    np.testing.assert_array_equal(f, again_f)


def test_bench_table_and_plots(bench_result):
    table = bench.format_table(bench_result)
    assert "| R(5) |" in table and "| embree |" in table
    import pathlib

    png = pathlib.Path(bench_result["files"]["rays_per_s_png"])
    assert png.stat().st_size > 1000 and png.read_bytes()[:4] == b"\x89PNG"


def test_error_metrics_count_wrong_prims_and_ulps():
    canon = np.array([0, 0, 2, 3])  # faces 0 and 1 are duplicates
    ref_t = np.array([1.0, 2.0, np.inf, 4.0])
    ref_p = np.array([0, 2, -1, 3])
    t = np.array([1.0, 2.0, 3.0, np.float32(4.0) + np.spacing(np.float32(4.0))], np.float64)
    p = np.array([1, 2, 3, 3])  # ray 0: duplicate (not wrong); ray 2: hit where ref missed
    m = bench.error_metrics(t, p, ref_t, ref_p, canon)
    assert m["wrong_prim"] == 1 and m["hit_miss_rate"] == 0.25
    assert m["t_ulps_max"] == pytest.approx(1.0)
    assert m["t_ulps_p50"] == 0.0


def test_plot_speed_vs_error_hook(tmp_path):
    rows = [("R(5)", 1e5, {"wrong_prim_rate": 0.0, "t_ulps_p99": 2.5}),
            ("embree", 2e6, {"wrong_prim_rate": 1e-4, "t_ulps_p99": 3.0})]
    path = tmp_path / "speed.png"
    bench.plot_speed_vs_error(rows, path)
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_state_bytes():
    # width 6: 3-bit counters, 10 levels per word; depth 7 -> one trail word
    assert overhead.state_bytes(6, 7, k=0) == 4
    assert overhead.state_bytes(6, 7, k=5) == 4 + 5 * 4 + 4
    assert overhead.state_bytes(6, 7, k=5, cull="distance") == 4 + 5 * 8 + 4
    assert overhead.state_bytes(6, 7, k=5, cull="parent") == 4 + 5 * 4
    assert overhead.state_bytes(6, 7) == 7 * 5 * 4
    assert overhead.state_bytes(6, 7, cull="full") == 7 * 5 * 8
    # width 2: 1-bit counters, 32 levels per word
    assert overhead.state_bytes(2, 33, k=0) == 8
    assert overhead.state_bytes(2, 33) == 33 * 4


@pytest.fixture(scope="module")
def overhead_result(small_mesh):
    """F, R(0) and R(k_F), k_F = F's deepest stack use over all rays (F+cull skipped: time)."""
    import trail

    v, f = small_mesh
    bvh = trail.build(v, f, width=6)
    rs = bench.make_rays(v, f, "camera", N_RAYS, seed=0)
    hit = trail.closest_hit_full_stack(bvh, rs.origins.astype(np.float32),
                                       rs.directions.astype(np.float32), stats=True)
    k_f = int(np.asarray(hit.stats.max_stack).max())
    res = overhead.run_overhead([("piece", (v, f))], widths=(6,), ks=sorted({0, k_f}),
                                kinds=("camera",), rays=N_RAYS, fcull=False, out_dir=None,
                                verbose=False, workers=2)
    return res, k_f


def test_overhead_is_zero_when_the_short_stack_holds_F_stack(overhead_result):
    res, k_f = overhead_result
    kr = res["results"]["piece"]["6"]["kinds"]["camera"]
    rows = {r["name"]: r for r in kr["rows"]}
    assert kr["F_max_stack"] == k_f and k_f > 0
    full = rows[f"R({k_f})"]
    assert full["overhead_steps"] == 0.0
    assert full["restarts"]["max"] == 0
    assert full["steps"] == rows["F"]["steps"]
    assert full["prim_tests"] == rows["F"]["prim_tests"]
    assert full["fits_rays"] == N_RAYS and full["fits_mismatch"] == 0
    # and the stackless R(0) restarts on some rays (else the check above proves nothing)
    assert rows["R(0)"]["restarts"]["max"] > 0
    assert rows["R(0)"]["fits_mismatch"] == 0
    assert rows["F"]["overhead_steps"] == 0.0


def test_overhead_markdown(overhead_result):
    res, k_f = overhead_result
    md = overhead.markdown(res)
    assert "published, binary (B&A-M 2013, time)" in md and "+82.0%" in md
    assert "| piece | 6 |" in md


def test_padding_keeps_every_count(small_mesh):
    import trail

    v, f = small_mesh
    bvh = trail.build(v, f, width=6)
    padded = overhead.pad_bvh(bvh, nodes=bvh.num_nodes + 7, triangles=bvh.num_triangles + 5,
                              depth=bvh.depth + 11)
    assert padded.trail_words == bvh.trail_words + 1
    rs = bench.make_rays(v, f, "camera", N_RAYS, seed=0)
    o, d = rs.origins.astype(np.float32), rs.directions.astype(np.float32)
    a = trail.closest_hit(bvh, o, d, stack_size=0, stats=True)
    b = trail.closest_hit(padded, o, d, stack_size=0, stats=True)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.prim, b.prim)
    for x, y in zip(a.stats, b.stats):
        np.testing.assert_array_equal(x, y)
