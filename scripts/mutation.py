"""Mutation score of trail's traversal modules, measured with cosmic-ray.

    python scripts/mutation.py run --sample 2      # 2 mutants per module, seed 27 (the sampled mode)
    python scripts/mutation.py run --full          # every mutant of every module (the full mode)
    python scripts/mutation.py run --full --stage prove   # the kill command with the theorems and trail prove too
    python scripts/mutation.py run --sample 1 --rerun-survivors --stage harness   # escalate the survivors
    python scripts/mutation.py report              # counts and the summary from the sessions so far
    python scripts/mutation.py kill MODULE         # the kill command cosmic-ray runs per mutant

``run`` makes one cosmic-ray session per module under ``out/mutation/`` (``MODULE.toml``, its
config, and ``MODULE.sqlite``, its mutants and results), marks the mutants outside the sample as
skipped (``--sample N``: N per module, drawn with ``random.Random(seed)``), and runs
``cosmic-ray exec``. A session is resumable: ``run`` again continues with the pending mutants
(``--fresh`` starts over). Then ``report`` writes ``out/mutation/report.json`` (every mutant with
its outcome) and ``out/mutation/summary.md`` (the counts per module and every survivor's diff).

cosmic-ray applies one mutant at a time to the source file in place, runs the kill command in a
new process and restores the file. The command exits 0 when every test passes: the mutant
survived; anything else kills it, and a run past ``--timeout`` seconds is reported as timed out.
``run`` refuses to start when ``trail/`` has uncommitted changes and checks after every session
that cosmic-ray restored it (after an interrupted run: ``git checkout trail/``).

Caches, so that no mutant can survive on the clean code's compiled program:

- every mutant runs in its own process (cosmic-ray's model), so JAX's in-memory caches (jit,
  the trace and lowering caches) and trail's per-object caches start empty;
- JAX's persistent compilation cache (trail.cache) points at this campaign's own folder,
  ``out/mutation/jax-cache``; its key is a hash of the HLO, so a mutant that changes a program
  changes its key and is compiled afresh, and a hit is the executable of exactly the program the
  mutant traced (a mutant whose program is unchanged is equivalent for that program);
- Python's bytecode cache: ``PYTHONPYCACHEPREFIX`` points at an empty folder per mutant, so no
  ``.pyc`` of the clean source is read (a ``.pyc`` is checked by source mtime in seconds and size;
  a same-size mutant written within the second would otherwise pass for the clean file);
- pytest's cache plugin is off (``-p no:cacheprovider``). Hypothesis's example database is
  left on: replaying a failure found earlier can only kill a mutant sooner.

Survivors that are equivalent mutants (the same behaviour under every input) are listed with a
one-line reason in ``properties/mutation_equivalents.toml``; ``report`` counts them as
equivalent. Any other survivor is a gap: ``report`` exits 1 while one is left.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import random
import shlex
import sqlite3
import subprocess
import sys
import tempfile
import time
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "out" / "mutation"
EQUIVALENTS = ROOT / "properties" / "mutation_equivalents.toml"
MODULES = ("restart", "restart_trail", "short_stack", "visit", "order", "full_stack", "lanes",
           "intersect", "api", "buckets")
SEED = 27
STAGES = ("fast", "harness", "prove")

# The fast kill command: a few tests per module that each compile little (one pytest process,
# -x: the first failure kills the mutant). CORE reaches the one traversal body through the public
# API: R(k) against F on the bunny and a box at widths 2 and 4, k = 0 and 1, both culling
# variants, fixed-interval queries, and the tie-break of the public path against the harness.
CORE = [
    "tests/test_traversal.py::test_restart_trail_equals_full_stack[2-0]",
    "tests/test_traversal.py::test_restart_trail_equals_full_stack[4-1]",
    "tests/test_traversal.py::test_stack_culling_variants_equal_full_stack[parent-2-1]",
    "tests/test_traversal.py::test_fixed_interval_queries_visit_the_same_leaves_in_order",
    "tests/test_traversal.py::test_no_leaf_twice_and_subset_of_full_stack[2-0]",
]
FAST = {
    "restart": CORE,
    "restart_trail": CORE,
    "short_stack": CORE,
    "visit": CORE + ["tests/test_traversal.py::test_nan_inf_rays_miss_without_hanging"],
    "order": CORE,
    "full_stack": ["tests/test_traversal.py::test_full_stack_equals_brute_force[2]"] + CORE,
    "lanes": ["tests/test_lanes.py",
              "tests/test_traversal.py::test_persistent_lanes_give_the_same_bits_and_counts_as_lockstep"],
    "intersect": ["tests/test_exactly_once.py::test_edge_sign_is_the_sign_at_the_moved_point_and_flips_with_the_edge",
                  # the exact edge function's sign inside and beyond its exact range (one small jit)
                  "tests/test_stability.py::test_exact_edge_function_has_the_float64_sign",
                  "tests/test_stability.py::test_exact_edge_function_is_never_of_the_wrong_sign_beyond_its_range",
                  # the triangle test's use of it: an edge the main path reads as 0 is decided
                  "tests/test_stability.py::test_fallback_decides_an_edge_the_main_path_reads_as_zero",
                  "tests/test_traversal.py::test_degenerate_triangles_are_never_hit"] + CORE[:1],
    "api": ["tests/test_traversal.py::test_output_shapes_and_dtypes_on_every_path",
            "tests/test_traversal.py::test_bad_arguments_raise_clear_errors",
            "tests/test_traversal.py::test_tmin_tmax_per_ray"] + CORE[:2],
    "buckets": ["tests/test_buckets.py::test_next_bucket_sizes",
                "tests/test_buckets.py::test_depth_bucket_rounds_up_to_the_step_within_the_trail",
                "tests/test_buckets.py::test_bucket_shape_and_validity",
                "tests/test_buckets.py::test_padding_same_bits_on_bunny",
                # a bucket rule's mutant mostly changes only the padding, which changes no bit:
                # what it changes is which sizes share a program
                "tests/test_buckets.py::test_second_mesh_of_a_seen_size_compiles_nothing"],
}
# --stage harness adds the Hypothesis theorems of CI on the property harness, whose traversal
# takes k and N as traced values (the code paths of a traced stack size and width, which the
# public programs, k and N static, never trace).
HARNESS = ["tests/test_properties.py::test_theorem"]
# --stage prove adds, after those, the bounded-exhaustive proof at the tiny bounds (every module above is on
# its path: the public program, persistent lanes, buckets) after the fast tests pass.
PROVE = ["-m", "trail.cli", "prove", "--bounds", "tiny", "--repro-dir"]


def kill(module: str, stage: str) -> int:
    """Run the kill command of one mutant of ``module``: exit 0 means every test passed."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT)
    env.setdefault("TRAIL_COMPILATION_CACHE_DIR", str(OUT / "jax-cache"))
    with tempfile.TemporaryDirectory(prefix="trail-mut-") as tmp:
        env["PYTHONPYCACHEPREFIX"] = str(pathlib.Path(tmp) / "pyc")
        cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *FAST[module]]
        rc = subprocess.call(cmd, cwd=ROOT, env=env)
        if rc != 0 or stage == "fast":
            return rc
        rc = subprocess.call([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *HARNESS],
                             cwd=ROOT, env=env)
        if rc != 0 or stage == "harness":
            return rc
        return subprocess.call([sys.executable, *PROVE, str(pathlib.Path(tmp) / "found")],
                               cwd=ROOT, env=env)


def _cosmic(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "cosmic_ray.cli", *args], cwd=ROOT, check=True)


def _trail_clean() -> bool:
    return subprocess.call(["git", "diff", "--quiet", "--", "trail"], cwd=ROOT) == 0


def run(args) -> int:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome, WorkResult

    if not _trail_clean():
        sys.exit("trail/ has uncommitted changes: cosmic-ray mutates it in place; commit or stash first")
    OUT.mkdir(parents=True, exist_ok=True)
    os.environ["TRAIL_COMPILATION_CACHE_DIR"] = str(OUT / "jax-cache")  # the kill commands inherit it
    for module in args.modules:
        cfg, db = OUT / f"{module}.toml", OUT / f"{module}.sqlite"
        test_command = shlex.join([sys.executable, str(ROOT / "scripts" / "mutation.py"), "kill", module,
                                   "--stage", args.stage])
        cfg.write_text("[cosmic-ray]\n"
                       f'module-path = "trail/{module}.py"\n'
                       f"timeout = {float(args.timeout)}\n"
                       "excluded-modules = []\n"
                       f"test-command = {json.dumps(test_command)}\n\n"
                       "[cosmic-ray.distributor]\n"
                       'name = "local"\n')
        fresh = args.fresh or not db.exists()
        if fresh:
            db.unlink(missing_ok=True)
            _cosmic("init", str(cfg), str(db))
        with use_db(str(db), WorkDB.Mode.open) as work_db:
            items = sorted(work_db.work_items, key=lambda w: (w.mutations[0].start_pos, w.mutations[0].operator_name,
                                                              w.mutations[0].occurrence))
            order = list(range(len(items)))
            random.Random(f"{args.seed}:{module}").shuffle(order)  # a larger sample extends a smaller one
            keep = set(order if args.sample is None else order[: args.sample])
            if fresh:
                skip = [w.job_id for i, w in enumerate(items) if i not in keep]
                if skip:
                    work_db.set_multiple_results(skip, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
            else:  # a resumed run with a larger sample: un-skip the mutants it adds
                done = {w.job_id: r for w, r in work_db.completed_work_items}
                add = [items[i].job_id for i in keep
                       if done.get(items[i].job_id) is not None
                       and done[items[i].job_id].worker_outcome == WorkerOutcome.SKIPPED]
                if add:
                    with sqlite3.connect(db) as con:
                        con.executemany("DELETE FROM work_results WHERE job_id = ?", [(j,) for j in add])
            if args.rerun_survivors:
                again = [w.job_id for w, r in work_db.completed_work_items if r.test_outcome == TestOutcome.SURVIVED]
                with sqlite3.connect(db) as con:
                    con.executemany("DELETE FROM work_results WHERE job_id = ?", [(j,) for j in again])
                print(f"{module}: {len(again)} survivors again, stage {args.stage}", flush=True)
            print(f"{module}: {len(items)} mutants, running {len(keep)}", flush=True)
        if args.baseline:  # the kill command must pass on the clean code, or every mutant is "killed"
            t0 = time.time()
            if kill(module, args.stage) != 0:
                sys.exit(f"{module}: the kill command fails on the clean code")
            base = OUT / "baseline.json"
            seen = json.loads(base.read_text()) if base.exists() else {}
            seen[f"{module}:{args.stage}"] = round(time.time() - t0, 1)
            base.write_text(json.dumps(seen, indent=1))
        t0 = time.time()
        try:
            _cosmic("exec", str(cfg), str(db))
        finally:
            if not _trail_clean():
                print(f"trail/{module}.py was left mutated: git checkout trail/", file=sys.stderr)
                return 2
        print(f"{module}: {time.time() - t0:.0f} s", flush=True)
    return report(args)


def _equivalents() -> list[dict]:
    if not EQUIVALENTS.exists():
        return []
    return tomllib.loads(EQUIVALENTS.read_text()).get("mutant", [])


def _is_equivalent(entry: dict, module: str, spec) -> bool:
    return (entry["module"] == f"trail/{module}.py" and entry["line"] == spec.start_pos[0]
            and entry["operator"] == spec.operator_name and entry.get("occurrence", spec.occurrence) == spec.occurrence)


def report(args) -> int:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome

    equivalents = _equivalents()
    rows, counts = [], {}
    for module in MODULES:
        db = OUT / f"{module}.sqlite"
        if not db.exists():
            continue
        c = counts.setdefault(module, dict(mutants=0, run=0, killed=0, survived=0, timed_out=0,
                                           equivalent=0, incompetent=0, pending=0))
        with use_db(str(db), WorkDB.Mode.open) as work_db:
            done = {w.job_id: r for w, r in work_db.completed_work_items}
            for w in work_db.work_items:
                c["mutants"] += 1
                spec, r = w.mutations[0], done.get(w.job_id)
                if r is not None and r.worker_outcome == WorkerOutcome.SKIPPED:
                    continue
                if r is None:
                    outcome = "pending"
                elif r.worker_outcome != WorkerOutcome.NORMAL or r.test_outcome == TestOutcome.INCOMPETENT:
                    outcome = "incompetent"
                elif r.test_outcome == TestOutcome.KILLED and "SyntaxError" in (r.output or ""):
                    outcome = "incompetent"  # not a program (e.g. a signature's bare * made a %)
                elif r.test_outcome == TestOutcome.KILLED:
                    outcome = "timed_out" if (r.output or "").strip() == "timeout" else "killed"
                else:
                    eq = [e for e in equivalents if _is_equivalent(e, module, spec)]
                    outcome = "equivalent" if eq else "survived"
                c[outcome] += 1
                c["run"] += outcome != "pending"
                reason = next((e["reason"] for e in equivalents if _is_equivalent(e, module, spec)), None)
                rows.append(dict(module=f"trail/{module}.py", line=spec.start_pos[0], column=spec.start_pos[1],
                                 operator=spec.operator_name, occurrence=spec.occurrence, outcome=outcome,
                                 reason=reason, diff=(r.diff if r is not None else None), job_id=w.job_id))
    OUT.mkdir(parents=True, exist_ok=True)
    total = {k: sum(c[k] for c in counts.values()) for k in next(iter(counts.values()), {})}
    (OUT / "report.json").write_text(json.dumps(dict(counts=counts, total=total, mutants=rows), indent=1))
    keys = ("mutants", "run", "killed", "timed_out", "equivalent", "survived", "incompetent", "pending")
    lines = ["# Mutation report (cosmic-ray)", "",
             "| module | " + " | ".join(k.replace("_", " ") for k in keys) + " |",
             "|---|" + "---:|" * len(keys)]
    for module, c in counts.items():
        lines.append(f"| trail/{module}.py | " + " | ".join(str(c[k]) for k in keys) + " |")
    if total:
        lines.append("| **total** | " + " | ".join(f"**{total[k]}**" for k in keys) + " |")
        scored = total["killed"] + total["timed_out"] + total["survived"]
        if scored:
            lines += ["", f"Score (killed + timed out over the non-equivalent mutants run): "
                          f"{total['killed'] + total['timed_out']} / {scored} = "
                          f"{100 * (total['killed'] + total['timed_out']) / scored:.0f} %."]
    for title, which in (("Survivors", "survived"), ("Equivalent", "equivalent")):
        chosen = [r for r in rows if r["outcome"] == which]
        if chosen:
            lines += ["", f"## {title}", ""]
            for r in chosen:
                lines += [f"- `{r['module']}:{r['line']}` {r['operator']} (occurrence {r['occurrence']})"
                          + (f": {r['reason']}" if r["reason"] else ""), "", "```diff", (r["diff"] or "").strip(), "```", ""]
    (OUT / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines[: 4 + len(counts) + 3]))
    return 1 if total.get("survived") else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="init and execute the sessions, then report")
    mode = r.add_mutually_exclusive_group(required=True)
    mode.add_argument("--sample", type=int, help="mutants per module, drawn with --seed (the sampled mode)")
    mode.add_argument("--full", action="store_true", help="every mutant")
    r.add_argument("--seed", type=int, default=SEED)
    r.add_argument("--modules", type=lambda s: s.split(","), default=list(MODULES))
    r.add_argument("--stage", choices=STAGES, default="fast",
                   help="fast: the tests of FAST; harness: those, then HARNESS; prove: those, then trail prove --bounds tiny")
    r.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant (then: timed out)")
    r.add_argument("--fresh", action="store_true", help="start the sessions over")
    r.add_argument("--rerun-survivors", action="store_true",
                   help="run the survivors again, with this --stage (escalate: fast, then harness, then prove)")
    r.add_argument("--no-baseline", dest="baseline", action="store_false",
                   help="skip the clean run of each module's kill command (out/mutation/baseline.json)")
    sub.add_parser("report", help="count the sessions' outcomes")
    k = sub.add_parser("kill", help="the kill command of one mutant (cosmic-ray's test-command)")
    k.add_argument("module", choices=MODULES)
    k.add_argument("--stage", choices=STAGES, default="fast")
    args = p.parse_args(argv)
    if args.cmd == "kill":
        return kill(args.module, args.stage)
    if args.cmd == "run":
        bad = [m for m in args.modules if m not in MODULES]
        if bad:
            p.error(f"unknown modules {bad}")
        return run(args)
    return report(args)


if __name__ == "__main__":
    sys.exit(main())
