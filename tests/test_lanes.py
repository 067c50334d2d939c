"""trail.lanes.only_where: the work-saving conditional must give exactly the select's bits."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from trail import lanes


def _fn(x, y):
    return jnp.sin(x) * y, (x > 0).astype(jnp.int32)


def _skip(x, y):
    return y, jnp.asarray(-1, jnp.int32)


def _select(need, x, y):
    a, b = _fn(x, y), _skip(x, y)
    return tuple(jnp.where(need, p, q) for p, q in zip(a, b))


@pytest.mark.parametrize("pattern", ["none", "one", "few", "half", "most", "all"])
@pytest.mark.parametrize("bucket", [None, 1 / 8, 1 / 4])
def test_only_where_under_vmap_equals_the_select(pattern, bucket):
    n = 2 * lanes.MIN_PACK  # packing is used from MIN_PACK lanes on
    rng = np.random.default_rng(0)
    share = {"none": 0, "one": 1 / n, "few": 0.1, "half": 0.5, "most": 0.9, "all": 1}[pattern]
    need = jnp.asarray(rng.random(n) < share) if pattern not in ("one",) else jnp.arange(n) == 37
    x = jnp.asarray(rng.normal(size=n), jnp.float32)
    y = jnp.asarray(rng.normal(size=n), jnp.float32)
    got = jax.jit(jax.vmap(lambda c, a, b: lanes.only_where(_fn, _skip, c, a, b, bucket=bucket)))(need, x, y)
    want = jax.vmap(_select)(need, x, y)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.shape == w.shape
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_only_where_small_pools_take_the_select():
    n = lanes.MIN_PACK // 4
    need = jnp.arange(n) % 3 == 0
    x = jnp.linspace(-2, 2, n, dtype=jnp.float32)
    got = jax.vmap(lambda c, a: lanes.only_where(_fn, _skip, c, a, a))(need, x)
    want = jax.vmap(lambda c, a: _select(c, a, a))(need, x)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_only_where_one_lane_nested_vmap_and_unbatched_arguments():
    x = jnp.asarray([[0.5, -1.0, 2.0], [3.0, -0.25, 1.5]], jnp.float32)
    y = jnp.float32(2.0)  # unbatched
    need = x > 0
    got = jax.vmap(jax.vmap(lambda c, a: lanes.only_where(_fn, _skip, c, a, y)))(need, x)
    want = jax.vmap(jax.vmap(lambda c, a: _select(c, a, y)))(need, x)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    for c in (True, False):  # one lane: a cond
        one = lanes.only_where(_fn, _skip, jnp.asarray(c), x[0, 0], y)
        for g, w in zip(one, _select(jnp.asarray(c), x[0, 0], y)):
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
