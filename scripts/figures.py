#!/usr/bin/env python
"""Regenerate every figure in README.md and docs/, and the tables behind them, in one run.

    python scripts/figures.py                 # the full runs (about 2 hours on one 2-core machine)
    python scripts/figures.py --fast          # fewer rays and meshes: minutes; figures in out/figures
    python scripts/figures.py --list          # the commands, in order, without running them
    python scripts/figures.py --only bench,speed_vs_error

Each step is one command of the repository, run as a subprocess in the repository root, in
order (later steps read what earlier ones wrote under out/). Figures go to docs/*.png; the
tables go to out/ as JSON and Markdown, and each docs page names the command that made its
table. ``--fast`` keeps every figure's axes and rows but measures fewer rays (and, for the
stability run, the ``--quick`` subset), so its numbers are noisier and its hard-case counts
smaller; it writes its figures to out/figures/ (``--figures DIR`` to choose), so the ones in
docs/ are replaced only by a full run, or on purpose.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shlex
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parent.parent
PY = sys.executable


def steps(fast: bool, figures: str) -> list[tuple[str, list[str], str]]:
    """(name, command, what it writes), in the order they must run; figures go to ``figures``."""
    bench_rays = "65536" if fast else "262144"
    return [
        ("bench", [PY, "-m", "trail.cli", "bench", "bunny", "--rays", bench_rays],
         "out/bench/bench-bunny-w6.json (every row of the speed and accuracy tables)"),
        ("stability", [PY, "scripts/stability.py"] + (["--quick"] if fast else []),
         "out/stability.json (hard-case misses, parity, t error)"),
        ("speed_vs_error", [PY, "scripts/speed_vs_error.py", "--out", f"{figures}/speed_vs_error.png"],
         f"{figures}/speed_vs_error.png from the two runs above"),
        ("heatmaps", [PY, "scripts/heatmaps.py", "bunny", "--width", "6",
                      "--size", "96" if fast else "192", "--out", f"{figures}/heatmaps.png"],
         f"{figures}/heatmaps.png (steps per pixel of F and R(k), restarts)"),
        ("scale", [PY, "scripts/scale.py", "--out-dir", "out/scale"]
         + (["--max-rays", str(1 << 18), "--max-level", "1", "--repeats", "1"] if fast else []),
         "out/scale/scale.json and scale.png (rays/s against rays and against triangles)"),
        ("fit_pose", [PY, "scripts/fit_pose.py", "--png", f"{figures}/fit_pose.png"]
         + (["--steps", "60", "--size", "48"] if fast else ["--steps", "300", "--angle", "20"]),
         f"{figures}/fit_pose.png (a pose fitted through jax.grad of the hits)"),
        ("overhead", [PY, "scripts/overhead_table.py"]
         + (["--rays", "2048", "--widths", "4,6"] if fast else ["--shared"]),
         "out/overhead/overhead.md (the table of docs/overhead.md)"),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fast", action="store_true", help="fewer rays and meshes: minutes, not hours")
    ap.add_argument("--list", action="store_true", help="print the commands and exit")
    ap.add_argument("--only", default="", help="comma-separated step names (default: all)")
    ap.add_argument("--figures", default=None,
                    help="where the figures go (default: docs, with --fast out/figures)")
    a = ap.parse_args(argv)
    figures = a.figures or ("out/figures" if a.fast else "docs")
    if not a.list:
        (ROOT / figures).mkdir(parents=True, exist_ok=True)
    plan = steps(a.fast, figures)
    names = [n for n, _, _ in plan]
    only = [s for s in a.only.split(",") if s]
    unknown = sorted(set(only) - set(names))
    if unknown:
        ap.error(f"unknown step(s) {', '.join(unknown)}; the steps are {', '.join(names)}")
    plan = [p for p in plan if not only or p[0] in only]
    for name, cmd, writes in plan:
        shown = " ".join(shlex.quote(c if c != PY else "python") for c in cmd)
        print(f"== {name}: {shown}\n   writes {writes}", flush=True)
        if a.list:
            continue
        start = time.perf_counter()
        rc = subprocess.call(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
        if rc:
            print(f"figures.py: step {name} failed (exit {rc})", file=sys.stderr)
            return rc
        print(f"   {name}: {time.perf_counter() - start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
