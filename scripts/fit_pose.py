"""Recover a rigid transform of a real mesh from a depth image, by gradient descent through
trail.closest_hit and trail.refit.

    python scripts/fit_pose.py                          # bunny, 64x64, 15 degrees, 0.1 extent
    python scripts/fit_pose.py --steps 300 --angle 20 --png docs/fit_pose.png
    python scripts/fit_pose.py --bench                  # also: rays/s of a gradient vs a forward call

A pinhole camera looks at the mesh; the target is the depth image (hit.t per pixel) of the
mesh moved by a known rotation (``--angle`` degrees about a fixed oblique axis, through the
mesh's centre) and translation (``--shift`` times the mesh's extent). The pose starts at the
identity and is fitted by Adam (plain JAX, step size decayed to zero on a cosine) on the mean squared depth difference over the pixels
that both images hit: each step moves the vertices, refits the BVH (``trail.refit``: same
tree, new boxes), traces the rays (``trail.closest_hit``, R(5)) and differentiates the loss
with ``jax.grad`` (the derivative of each hit on its triangle's plane, visibility held fixed:
:mod:`trail.derivatives`). The whole step is one jitted function. Prints the loss and the pose
error (rotation angle in degrees, translation relative to the extent) per step, the time of a
gradient step against a forward call of the same rays and refit, and draws the loss curve and
the target, initial and final depth images into ``--png``.
"""

from __future__ import annotations

import argparse
import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import trail

AXIS = np.array([1.0, 2.0, 0.5])  # the rotation's axis (normalised), fixed so runs compare
SHIFT = np.array([0.6, -0.5, 0.62])  # the translation's direction


def rotation(w, xp=jnp):
    """The rotation matrix of axis-angle w [3] (Rodrigues), smooth at w = 0; ``xp`` is jax.numpy
    (traced, differentiable) or numpy."""
    th2 = xp.sum(w * w)
    small = th2 < 1e-12
    th = xp.sqrt(xp.where(small, 1.0, th2))
    a = xp.where(small, 1.0 - th2 / 6, xp.sin(th) / th)
    b = xp.where(small, 0.5 - th2 / 24, (1 - xp.cos(th)) / xp.where(small, 1.0, th2))
    k = xp.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    return xp.eye(3) + a * k + b * (k @ k)


class Scene(NamedTuple):
    bvh: trail.BVH
    vertices: np.ndarray
    faces: np.ndarray
    centre: np.ndarray
    extent: float
    origins: jax.Array
    directions: jax.Array


def scene(mesh: str = "bunny", size: int = 64, width: int = 6) -> Scene:
    """The mesh, its BVH and a size x size pinhole camera looking at it from +z."""
    v, f = trail.load(mesh)
    v = np.asarray(v, np.float32)
    lo, hi = v.min(0), v.max(0)
    centre = (lo + hi) / 2
    extent = float(np.max(hi - lo))
    eye = centre + np.array([0.3, 0.2, 2.5]) * extent
    look = centre - eye
    look /= np.linalg.norm(look)
    right = np.cross(look, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, look)
    s = (np.arange(size) + 0.5) / size * 2 - 1
    half = 0.7 * extent / np.linalg.norm(centre - eye)  # tan of half the field of view
    px, py = np.meshgrid(s * half, -s * half)
    d = look + px[..., None] * right + py[..., None] * up
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.broadcast_to(eye, d.shape)
    return Scene(trail.build(v, f, width=width), v, f, centre, extent,
                 jnp.asarray(o.reshape(-1, 3), jnp.float32), jnp.asarray(d.reshape(-1, 3), jnp.float32))


def moved(sc: Scene, pose):
    """The vertices under pose = (axis-angle [3], translation in extents [3])."""
    w, s = pose[:3], pose[3:]
    c = jnp.asarray(sc.centre)
    return (jnp.asarray(sc.vertices) - c) @ rotation(w).T + c + s * sc.extent


def render(sc: Scene, pose, stack_size: int = 5):
    """The hit of every pixel's ray on the mesh under ``pose`` (refit, then R(k))."""
    bvh = trail.refit(sc.bvh, moved(sc, pose), sc.faces)
    return trail.closest_hit(bvh, sc.origins, sc.directions, stack_size=stack_size)


def loss_of(sc: Scene, pose, target_t):
    """Mean squared depth difference (in extents) over the pixels both images hit, and the
    depth image at ``pose`` (inf where a pixel's ray misses)."""
    h = render(sc, pose)
    both = (h.prim >= 0) & jnp.isfinite(target_t)
    diff = jnp.where(both, h.t - jnp.where(both, target_t, 0.0), 0.0) / sc.extent
    return jnp.sum(diff * diff) / jnp.maximum(jnp.sum(both), 1), h.t


def pose_error(pose, true):
    """(rotation error in degrees, translation error in extents) of pose against true."""
    pose, true = np.asarray(pose, np.float64), np.asarray(true, np.float64)
    r = rotation(pose[:3], np).T @ rotation(true[:3], np)
    angle = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0)))
    return float(angle), float(np.linalg.norm(pose[3:] - true[3:]))


def true_pose(angle: float, shift: float):
    w = AXIS / np.linalg.norm(AXIS) * np.radians(angle)
    s = SHIFT / np.linalg.norm(SHIFT) * shift
    return jnp.asarray(np.concatenate([w, s]), jnp.float32)


class History(NamedTuple):
    loss: list
    rotation_error: list
    translation_error: list
    pose: np.ndarray
    target: np.ndarray
    initial: np.ndarray
    final: np.ndarray
    step_seconds: float  # one jitted gradient step, steady state
    forward_seconds: float  # one jitted forward call (refit + closest_hit), same rays


def fit(mesh: str = "bunny", size: int = 64, steps: int = 200, angle: float = 15.0,
        shift: float = 0.1, lr: float = 0.02, verbose: bool = True, timings: bool = True) -> History:
    """Fit the pose; returns the loss and pose error before every step and after the last, the
    depth images and (``timings``) the steady-state time of a step and of a forward call."""
    sc = scene(mesh, size)
    true = true_pose(angle, shift)

    @jax.jit
    def step(pose, m, v, i, target_t):
        """One Adam step; also the loss and the depth image at ``pose``, before the step."""
        (loss, depth), g = jax.value_and_grad(loss_of, argnums=1, has_aux=True)(sc, pose, target_t)
        b1, b2 = 0.9, 0.999  # Adam (Kingma and Ba), plain JAX
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        mh = m / (1 - b1 ** (i + 1))
        vh = v / (1 - b2 ** (i + 1))
        rate = lr * 0.5 * (1 + jnp.cos(jnp.pi * i / steps))  # cosine decay to zero
        return pose - rate * mh / (jnp.sqrt(vh) + 1e-8), m, v, loss, depth

    pose = jnp.zeros(6, jnp.float32)
    m = v = jnp.zeros(6, jnp.float32)
    zero = jnp.asarray(0.0, jnp.float32)
    none = jnp.full(sc.origins.shape[0], jnp.inf, jnp.float32)
    target_t = step(true, m, v, zero, none)[4]  # the same program renders the target
    hist = History([], [], [], None, np.asarray(target_t), None, None, 0.0, 0.0)
    for i in range(steps + 1):
        rot, tr = pose_error(pose, true)
        new, m1, v1, loss, depth = step(pose, m, v, jnp.asarray(i, jnp.float32), target_t)
        hist.loss.append(float(loss))
        hist.rotation_error.append(rot)
        hist.translation_error.append(tr)
        if i == 0:
            hist = hist._replace(initial=np.asarray(depth))
        if i == steps:  # the last call only measures the final pose
            hist = hist._replace(final=np.asarray(depth))
            break
        pose, m, v = new, m1, v1
        if verbose:
            print(f"step {i:4d}  loss {float(loss):.3e}  rotation error {rot:9.3e} deg  "
                  f"translation error {tr:9.3e} extents", flush=True)
    step_s = fwd_s = float("nan")
    if timings:  # steady state: the step, and a forward call of the same rays (compiled first)
        forward = jax.jit(lambda pose: render(sc, pose).t)
        step_s, fwd_s = _best_times([lambda: step(pose, m, v, zero, target_t), lambda: forward(pose)])
    if verbose:
        print(f"final      loss {hist.loss[-1]:.3e}  rotation error {hist.rotation_error[-1]:9.3e} deg  "
              f"translation error {hist.translation_error[-1]:9.3e} extents")
    return hist._replace(pose=np.asarray(pose), step_seconds=step_s, forward_seconds=fwd_s)


def _best_times(fns, repeats: int = 15) -> list:
    """The best wall time of each of ``fns`` over ``repeats`` interleaved rounds (after one
    call each): the machine may be shared, and the best time is the least disturbed."""
    for fn in fns:
        jax.block_until_ready(fn())
    best = [np.inf] * len(fns)
    for _ in range(repeats):
        for j, fn in enumerate(fns):
            t0 = time.perf_counter()
            jax.block_until_ready(fn())
            best[j] = min(best[j], time.perf_counter() - t0)
    return best


def draw(hist: History, size: int, path: str, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 3.6))
    ax = fig.add_subplot(1, 4, 1)
    ax.semilogy(hist.loss, label="loss (mean squared depth, extents²)")
    ax2 = ax.twinx()
    ax2.plot(hist.rotation_error, color="C1", label="rotation error (deg)")
    ax2.plot(np.asarray(hist.translation_error) * 100, color="C2",
             label="translation error (% of extent)")
    ax2.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_title("loss and pose error")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7, loc="upper right")
    finite = np.isfinite(hist.target)
    lo, hi = np.percentile(hist.target[finite], [1, 99])
    for j, (img, name) in enumerate(((hist.target, "target"), (hist.initial, "before (identity)"),
                                     (hist.final, "after"))):
        a = fig.add_subplot(1, 4, j + 2)
        a.imshow(np.where(np.isfinite(img), img, np.nan).reshape(size, size), vmin=lo, vmax=hi,
                 cmap="viridis")
        a.set_title(f"depth: {name}")
        a.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def bench(mesh: str = "bunny", size: int = 64, repeats: int = 15) -> dict:
    """Rays/s of closest_hit alone against jax.grad of a loss over hit.t, same rays, same run:
    with respect to the origins and directions, and to the vertices through refit."""
    sc = scene(mesh, size)
    bvh, o, d = sc.bvh, sc.origins, sc.directions
    v = jnp.asarray(sc.vertices)

    def loss_rays(o, d):
        h = trail.closest_hit(bvh, o, d)
        return jnp.sum(jnp.where(h.prim >= 0, h.t, 0.0))

    def loss_vertices(vv):
        h = trail.closest_hit(trail.refit(bvh, vv, sc.faces), o, d)
        return jnp.sum(jnp.where(h.prim >= 0, h.t, 0.0))

    from trail import buckets, derivatives

    hit = trail.closest_hit(bvh, o, d)
    rows = buckets.bucket(bvh)
    t0, t1 = jnp.zeros(o.shape[0], jnp.float32), jnp.full(o.shape[0], jnp.inf, jnp.float32)

    def loss_rule(o, d, t, prim, u, v):  # the derivative rule alone: the hits are given
        h = derivatives.hit(lambda *_: trail.Hit(t, prim, u, v), rows, o, d, t0, t1)
        return jnp.sum(jnp.where(h.prim >= 0, h.t, 0.0))

    cases = {
        "closest_hit (forward)": (jax.jit(lambda o, d: trail.closest_hit(bvh, o, d).t), (o, d)),
        "the rule alone (grad, hits given)": (jax.jit(jax.grad(loss_rule, argnums=(0, 1))),
                                              (o, d, hit.t, hit.prim, hit.u, hit.v)),
        "grad wrt origins, directions": (jax.jit(jax.grad(loss_rays, argnums=(0, 1))), (o, d)),
        "refit + closest_hit (forward)": (jax.jit(lambda vv: trail.closest_hit(trail.refit(bvh, vv, sc.faces), o, d).t), (v,)),
        "grad wrt vertices (through refit)": (jax.jit(jax.grad(loss_vertices)), (v,)),
    }
    n = o.shape[0]
    first = {}
    for name, (fn, args) in cases.items():
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        first[name] = time.perf_counter() - t0
    best = _best_times([functools.partial(fn, *args) for fn, args in cases.values()], repeats)
    return {name: (n / b, b, first[name]) for name, b in zip(cases, best)}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", default="bunny")
    ap.add_argument("--size", type=int, default=64, help="image size in pixels (rays = size^2)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--angle", type=float, default=15.0, help="true rotation, degrees")
    ap.add_argument("--shift", type=float, default=0.1, help="true translation, in extents")
    ap.add_argument("--lr", type=float, default=0.02, help="Adam's step size")
    ap.add_argument("--png", default="docs/fit_pose.png")
    ap.add_argument("--bench", action="store_true",
                    help="also time a gradient against the forward traversal (rays/s)")
    a = ap.parse_args()
    hist = fit(a.mesh, a.size, a.steps, a.angle, a.shift, a.lr)
    rot0, tr0 = hist.rotation_error[0], hist.translation_error[0]
    rot, tr = hist.rotation_error[-1], hist.translation_error[-1]
    print(f"\n{a.mesh}, {a.size}x{a.size} rays, true pose {a.angle:g} deg and {a.shift:g} extents: "
          f"after {a.steps} steps rotation error {rot0:.2f} -> {rot:.2e} deg, translation error "
          f"{tr0:.4f} -> {tr:.2e} extents, loss {hist.loss[0]:.3e} -> {hist.loss[-1]:.3e}")
    print(f"gradient step {hist.step_seconds * 1e3:.1f} ms, forward call (refit + closest_hit) "
          f"{hist.forward_seconds * 1e3:.1f} ms: {hist.step_seconds / hist.forward_seconds:.2f}x "
          f"(jitted, steady state, {jax.devices()[0].platform})")
    if a.png:
        draw(hist, a.size, a.png,
             f"trail.closest_hit + trail.refit, jax.grad: {a.mesh}, {a.size}x{a.size} depth, "
             f"true pose {a.angle:g}° / {a.shift:g} extent; final error {rot:.1e}° / {tr:.1e} extent "
             f"after {a.steps} Adam steps")
        print(f"wrote {a.png}")
    if a.bench:
        print(f"\n| {a.size * a.size} rays, {a.mesh} | rays/s | ms | first call s |\n|---|---:|---:|---:|")
        for name, (rps, best, first) in bench(a.mesh, a.size).items():
            print(f"| {name} | {rps:,.0f} | {best * 1e3:.1f} | {first:.1f} |")


if __name__ == "__main__":
    main()
