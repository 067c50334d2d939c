"""Rays of another float width than the BVH: float64 rays for a float32 BVH are rounded to
float32 and traced in it, with one warning per process that says so and how to trace in float64
(a float64 BVH under jax.enable_x64()); float32 rays, Python lists and a float64 BVH warn nothing."""

from __future__ import annotations

import warnings

import jax
import numpy as np
import pytest

import trail
from trail import api


@pytest.fixture
def rays():
    v, f = trail.load("box")
    rng = np.random.default_rng(0)
    centre = v.mean(axis=0)
    o = np.broadcast_to(centre + 2 * np.ptp(v, axis=0), (64, 3)).astype(np.float64)
    d = (centre + rng.normal(scale=0.2 * np.ptp(v), size=(64, 3)) - o).astype(np.float64)
    return v, f, o, d


def caught(call):
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        out = call()
    return out, [x for x in w if "traced in it" in str(x.message)]


def test_float64_rays_for_a_float32_bvh_warn_once(rays, monkeypatch):
    v, f, o, d = rays
    bvh = trail.build(v, f, width=4)
    monkeypatch.setattr(api, "_warned_downcast", False)  # as in a fresh process
    hit, first = caught(lambda: trail.closest_hit(bvh, o, d, lanes=0))
    assert len(first) == 1, first
    message = str(first[0].message)
    assert "float64 rays for a float32 BVH" in message and "enable_x64" in message
    assert first[0].filename == __file__  # it points at the caller's line
    _, again = caught(lambda: trail.closest_hit(bvh, o, d, lanes=0))
    assert again == []  # once per process
    # the documented behaviour: the same bits as the rays rounded to float32 by the caller
    ref = trail.closest_hit(bvh, o.astype(np.float32), d.astype(np.float32), lanes=0)
    assert hit.t.dtype == np.float32 and hit.t.tobytes() == ref.t.tobytes()
    assert np.asarray(hit.prim).tolist() == np.asarray(ref.prim).tolist()
    assert (np.asarray(hit.prim) >= 0).any()


def test_no_warning_when_nothing_is_rounded(rays, monkeypatch):
    v, f, o, d = rays
    bvh = trail.build(v, f, width=4)
    monkeypatch.setattr(api, "_warned_downcast", False)
    _, w = caught(lambda: trail.closest_hit(bvh, o.astype(np.float32), d.astype(np.float32), lanes=0))
    assert w == []
    _, w = caught(lambda: trail.closest_hit(bvh, o[0].tolist(), d[0].tolist(), lanes=0))
    assert w == []  # a list of Python floats is not a float64 choice
    with jax.enable_x64(True):
        bvh64 = trail.build(v, f, width=4, dtype=np.float64)
        hit, w = caught(lambda: trail.closest_hit(bvh64, o, d, lanes=0))
    assert w == [] and hit.t.dtype == np.float64
    assert api._warned_downcast is False
