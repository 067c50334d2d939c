"""trail.lanes.only_where: the work-saving conditional must give exactly the select's bits."""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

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


# ---- run_pool against vmap(run_one): bounded-exhaustive over the driver's inputs ------------
#
# The pool's bookkeeping (queue, refills, result scatter, the alike shortcut) depends on the
# rays only through how many steps each takes and which are alike, so a kernel whose rays
# prescribe exactly that is every input the driver can see, up to the ray count: each ray is
# one of KINDS (done at once, 1, 2 or 3 steps, or alike: the root-miss class, one step and one
# shared result), for every ray count up to MAX_RAYS and every lane count up to one more than
# the rays. Each step folds the ray's value into its state, so a result written to the wrong
# ray, a lane stepped once too often or too rarely, or a refill that drops or repeats a ray
# changes the answer.

KINDS = (0, 1, 2, 3, "alike")
MAX_RAYS = 4


class _Ray(NamedTuple):
    steps: jax.Array
    value: jax.Array
    alike: jax.Array


def _kernel():
    # the state carries the ray's step budget, so running(state) can read it
    def init(r):
        return jnp.zeros((), jnp.int32), jnp.asarray(1, jnp.int32), r.steps

    def step(r, s):
        return s[0] + 1, s[1] * 7 + r.value, s[2]

    return lanes.Kernel(init, step, lambda s: s[0] < s[2], lambda s: (s[0], s[1]),
                        alike=lambda r: r.alike)


def _rays(kinds):
    steps = np.array([1 if k == "alike" else k for k in kinds], np.int32)
    value = np.array([5 if k == "alike" else 11 + i for i, k in enumerate(kinds)], np.int32)
    return steps, value, np.array([k == "alike" for k in kinds])


@functools.lru_cache(maxsize=None)
def _pool(n, n_lanes):
    kern = _kernel()
    return jax.jit(lambda s, v, a: lanes.run_pool(kern, _Ray, (s, v, a), n_lanes))


@functools.lru_cache(maxsize=None)
def _lockstep(n):
    kern = _kernel()
    return jax.jit(lambda s, v, a: jax.vmap(lambda *r: lanes.run_one(kern, _Ray(*r)))(s, v, a))


def test_run_pool_equals_lockstep_for_every_small_input():
    """Every ray count 1 ... MAX_RAYS, every lane count 1 ... rays + 1, every assignment of
    KINDS to the rays (step counts 0 ... 3 and the alike class): the pool's results are the
    lockstep's, ray for ray: 5^1 + ... + 5^4 = 780 ray sets, 3,710 pool runs."""
    runs = 0
    for n in range(1, MAX_RAYS + 1):
        for kinds in itertools.product(KINDS, repeat=n):
            s, v, a = _rays(kinds)
            want = [np.asarray(x) for x in _lockstep(n)(s, v, a)]
            assert (want[0] == s).all()  # the reference itself: each ray took its steps
            for n_lanes in range(1, n + 2):
                got = [np.asarray(x) for x in _pool(n, n_lanes)(s, v, a)]
                for g, w in zip(got, want):
                    np.testing.assert_array_equal(g, w, err_msg=f"kinds={kinds} lanes={n_lanes}")
                runs += 1
    assert runs == 3710
