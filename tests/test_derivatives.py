"""Derivatives of hits (trail.derivatives): the properties of properties/derivatives.py over
generated trees, the public functions' derivative bits against the formula rounded op by op
(eager and inside jit), and a planted fault that the properties catch."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings

import trail
from mutants import DERIVATIVE_MUTANTS
from properties import derivatives as PD
from properties import strategies as S
from properties.bench import make_rays

# small trees in one size class of the harness (16-wide, 32 nodes, 64 triangle rows, 16 rays),
# so that each traversal and the rule compile once
CASES = S.cases(max_nodes=12, max_depth=12, max_rays=16).filter(lambda c: c.bvh.num_triangles <= 64)


def _run(name, examples, seen=None, **kw):
    @settings(max_examples=examples, phases=[Phase.generate], derandomize=True, database=None,
              deadline=None, suppress_health_check=list(HealthCheck))
    @given(CASES)
    def check(case):
        out = PD.THEOREMS[name](case, **kw)
        if seen is not None:
            seen.append(out)

    check()


def test_derivative_properties_of_trails_hits():
    """On generated trees: R(k), F and brute force give the same derivative bits, equal to the
    formula rounded op by op (eagerly and inside one program of the caller's, under jvp and vjp,
    as ``trail check`` runs it); jacrev = jacfwd; zero derivatives without a hit, no NaN. One test, so
    that the three share their compiled traversals."""
    seen = []
    _run("derivatives_bit_identical", 12, seen)
    assert sum(s["rays with a derivative"] for s in seen) > 12  # 17 judged in the command's (in-program) mode
    _run("reverse_equals_forward", 4)
    seen = []
    _run("derivatives_zero_without_hit", 8, seen)
    assert sum(s["rays without a hit"] for s in seen) > 5


FD_EXAMPLES = 25


@pytest.mark.parametrize("mutant", sorted(DERIVATIVE_MUTANTS))
def test_finite_differences_hold_and_catch_a_planted_fault(mutant):
    """The finite-difference property (float64, origins, directions and vertices through refit)
    fails on the planted fault within its budget, and holds for the real rule on the same
    examples and the rest of the budget, judging enough coordinates to mean something."""
    caught = []
    with DERIVATIVE_MUTANTS[mutant]():
        with pytest.raises(AssertionError, match="central difference"):
            _run("derivatives_match_finite_differences", FD_EXAMPLES, caught)
    seen = []
    _run("derivatives_match_finite_differences", FD_EXAMPLES, seen)
    assert len(caught) < FD_EXAMPLES
    assert sum(s["judged"] for s in seen) > 100


def test_public_derivatives_are_the_formula_rounded_op_by_op():
    """closest_hit (R(5), persistent lanes, eagerly: the rule's own programs) and the brute
    force on trail.refit(bvh, vertices) inside the caller's jit (the rule fused into one program
    with the traversal and the refit): forward tangents and reverse cotangents of the rays are
    the same bits in both and the same as the formula evaluated with every operation rounded on
    its own (no FMA contraction); the gradient reaches the vertices through refit (the reference
    cotangents of the hit triangles' rows, summed per vertex), and vertices of triangles no ray
    hits get exactly zero. And the use that docs/derivatives.md shows runs and is right."""
    v, f = trail.load("bunny")
    bvh = trail.build(v, f, width=6)
    n = 2048  # more than the default lanes: the pool path
    rs = make_rays(v, f, "camera", n)
    o, d = (np.asarray(x, np.float32) for x in (rs.origins, rs.directions))
    vv = np.asarray(v, np.float32)
    rng = np.random.default_rng(5)
    do, dd = (rng.normal(size=(n, 3)).astype(np.float32) for _ in range(2))
    ct = tuple(rng.normal(size=n).astype(np.float32) for _ in range(3))
    fields = lambda h: (h.t, h.u, h.v)  # noqa: E731

    r5 = lambda o, d: trail.closest_hit(bvh, o, d, stack_size=5)  # noqa: E731
    h, tan = jax.jvp(r5, (o, d), (do, dd))
    cot = jax.vjp(lambda o, d: fields(r5(o, d)), o, d)[1](ct)
    assert tan.prim.dtype == jax.dtypes.float0

    @jax.jit
    def in_program(o, d, vv, do, dd, ct):
        brute = lambda o, d, vv: trail.closest_hit_brute_force(trail.refit(bvh, vv, f), o, d)  # noqa: E731
        tan = jax.jvp(lambda o, d: fields(brute(o, d, vv)), (o, d), (do, dd))[1]
        return tan, jax.vjp(lambda o, d, vv: fields(brute(o, d, vv)), o, d, vv)[1](ct)

    tan_b, (*cot_b, cot_v) = in_program(o, d, vv, do, dd, ct)
    bits = lambda x: np.asarray(x).view(np.uint32)  # noqa: E731
    for a, b in zip((tan.t, tan.u, tan.v, *cot), (*tan_b, *cot_b)):
        np.testing.assert_array_equal(bits(a), bits(b))
    prim = np.asarray(h.prim)
    hit = prim >= 0
    assert hit.sum() > 400
    tri = vv[f[np.where(hit, prim, 0)]]
    jac, ok = PD.reference_jacobian(o, d, tri, np.where(hit, np.asarray(h.t), 0), np.asarray(h.u), np.asarray(h.v))
    ok &= hit
    zeros = np.zeros_like(o)
    want = PD.reference_tangent(jac, ok, [np.where(ok[:, None], x, 0) for x in (do, dd, zeros, zeros, zeros)])
    for got, w in zip((tan.t, tan.u, tan.v), want):
        np.testing.assert_array_equal(bits(got), bits(w))
    want = PD.reference_cotangent(jac, ok, [np.where(ok, c, 0) for c in ct])
    for got, w in zip(cot, want[:2]):
        np.testing.assert_array_equal(bits(got), bits(w))
    # the vertices: each hit triangle's three vertex cotangents, summed (in float64) per vertex
    expect = np.zeros(vv.shape)
    for j in range(3):
        np.add.at(expect, f[np.where(ok, prim, 0)][ok, j], want[2 + j][ok])
    cot_v = np.asarray(cot_v)
    touched = np.zeros(len(vv), bool)
    touched[f[prim[ok]].ravel()] = True
    assert np.all(cot_v[~touched] == 0) and np.all(np.isfinite(cot_v))
    scale = np.abs(expect).max()
    np.testing.assert_allclose(cot_v, expect, rtol=1e-5, atol=1e-6 * scale)
    _check_the_use_in_the_docs(bvh, v, f, o, d)  # here: the same compiled traversal



def _check_the_use_in_the_docs(bvh, v, f, origins, directions):
    """docs/derivatives.md's snippet, run as it is: its gradient is 2 (t - target) dt/do per hit
    (dt/do = -n / (n . d), the formula's first row) and zero for misses."""
    import pathlib

    doc = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "derivatives.md").read_text()
    snippet = doc.split("```python\n")[1].split("```")[0]
    target = np.float32(0.8) * np.ones(len(origins), np.float32)
    space = {"trail": trail, "jax": jax, "jnp": jnp, "bvh": bvh, "origins": origins,
             "directions": directions, "target": target}
    exec(snippet, space)
    h = trail.closest_hit(bvh, origins, directions)
    hit = np.asarray(h.prim) >= 0
    tri = np.asarray(v, np.float64)[f[np.where(hit, np.asarray(h.prim), 0)]]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    dt_do = -n / np.sum(n * directions, axis=-1, keepdims=True)
    want = np.where(hit[:, None], 2 * (np.asarray(h.t, np.float64) - target)[:, None] * dt_do, 0)
    got = np.asarray(space["grad_o"])
    assert np.all(got[~hit] == 0) and hit.sum() > 400
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5 * np.abs(want).max())
