"""`trail check`: run every theorem for a budget and report what was covered.

Each theorem is run by Hypothesis in batches until its share of the budget (``--examples N``
generated examples, or ``--minutes M`` of wall time split evenly) is spent, the regression
corpus's cases of that theorem first (``fuzz/corpus``: every case there once found a fault, and
they come on top of the N). On a terminal a tqdm bar per theorem counts the examples with an ETA;
each theorem ends with one progress line (:func:`_line`; docs/prove.md explains its fields). The
closing table gives, per theorem, the examples run, the distinct widths, stack sizes and tree
shapes covered, and the failures. A failure is printed as a short paragraph (:func:`report`:
the theorem, the first ray where two traversals disagree, the smallest case found, the repro
file and the command that replays it); the whole case, both answers and the full message or
traceback go into the repro file, which every failure writes. Exit status 0 only when nothing
failed; a property that ran no example (a budget spent before the first) counts as failed, and
a budget below one example is a usage error (exit 2).

``--impl MODULE:NAME`` checks another implementation of :class:`properties.Traversal`
(default: trail's own kernels); its repro files record it, and ``trail replay`` runs them
against it. A theorem that takes no ``impl`` argument is reported as not stated for it (not
run, and not a failure), and so is one stated for a promise of the intersector (watertight,
exactly once: :func:`properties.protocol.intersector_of`) the implementation does not declare.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import time
import traceback

import numpy as np

from hypothesis import HealthCheck, Phase, Verbosity, example, given, seed, settings

from . import derivatives as D
from . import strategies as S
from . import theorems as T

ALL = {**{n: (f, "tree") for n, f in T.THEOREMS.items()},
       **{n: (f, "tree") for n, f in D.THEOREMS.items()},
       **{n: (f, "mesh") for n, f in T.MESH_THEOREMS.items()},
       **{n: (f, "hard") for n, f in T.HARD_THEOREMS.items()},
       **{n: (f, "closed") for n, f in T.CLOSED_MESH_THEOREMS.items()},
       **{n: (f, "square") for n, f in T.SQUARE_THEOREMS.items()}}


@dataclasses.dataclass
class Tally:
    name: str
    examples: int = 0  # examples checked: generated ones and corpus cases (not shrink steps)
    generated: int = 0  # the examples the budget counts
    corpus: int = 0  # regression cases of fuzz/corpus, run first
    shrinks: int = 0  # runs while Hypothesis shrank a failure
    widths: set = dataclasses.field(default_factory=set)
    ks: set = dataclasses.field(default_factory=set)
    shapes: set = dataclasses.field(default_factory=set)
    failures: list = dataclasses.field(default_factory=list)
    seconds: float = 0.0
    stated: bool = True  # False: the theorem is not stated for the implementation checked
    details: list = dataclasses.field(default_factory=list)  # per failure: the full message or traceback
    repros: list = dataclasses.field(default_factory=list)  # per failure: the repro file (or None)


def _coverage(t: Tally) -> str:
    return (f"widths:{len(t.widths)} k:{len(t.ks)} shapes:{len(t.shapes)} fail:{len(t.failures)}")


def _line(t: Tally, run: str = "") -> str:
    """The line each theorem ends with: ``[3/14] NAME  25 ex +2 corpus  widths:10 k:7 shapes:3
    fail:0  12.3s  (run 0:41 elapsed, ETA 2:10)``: generated examples, the corpus cases run
    first, the distinct widths N, stack sizes k and tree shapes (or meshes) covered, failures,
    the theorem's seconds and, for the whole run, the time so far and left."""
    extra = (f" +{t.corpus} corpus" if t.corpus else "") + (f" ({t.shrinks} re-runs to shrink the failure)"
                                                           if t.shrinks else "")
    return (f"{t.name:32s} {t.generated:5d} ex{extra}  {_coverage(t)}  {t.seconds:6.1f}s"
            + (f"  ({run})" if run else ""))


def takes_impl(fn) -> bool:
    """Whether a theorem function accepts ``impl`` (is stated for any implementation)."""
    import inspect

    return "impl" in inspect.signature(fn).parameters


def one_ray(theorem, case, details, most: int = 64):
    """The smallest failure of a mesh case: Hypothesis keeps the smallest mesh it reaches, but
    a case's rays come from one draw, so it rarely gets down to one ray. This tries each ray of
    ``case`` alone (the first ``most``) and returns (the one-ray case, its message) for the
    first that still fails, else ``(case, details)``."""
    import dataclasses

    n = len(case.origins)
    if n <= 1:
        return case, details
    for i in range(min(n, most)):
        one = dataclasses.replace(case, origins=case.origins[i:i + 1], directions=case.directions[i:i + 1],
                                  tmin=case.tmin[i:i + 1], tmax=case.tmax[i:i + 1],
                                  ray_kinds=tuple(case.ray_kinds[i:i + 1]))
        try:
            theorem(one)
        except AssertionError as e:
            return one, str(e)
        except Exception:  # a harness error on the reduced case: keep the case Hypothesis gave
            return case, details
    return case, details


def not_declared(fn, impl) -> tuple:
    """The promises of :data:`properties.protocol.INTERSECTOR` that theorem ``fn`` is stated
    for (its ``promises``: "watertight", "exactly_once") and ``impl`` does not declare."""
    from . import protocol

    return tuple(p for p in getattr(fn, "promises", ()) if not protocol.declares(impl, p))


def run_theorem(name: str, *, examples: int | None, seconds: float | None, batch: int = 25,
                start_seed: int = 0, out=None, repro_dir=None, impl=None, position: str = "",
                run_status=None) -> Tally:
    """Run one theorem for its budget; a failure is shrunk, reported (:func:`report`) and written
    as a repro file under ``repro_dir``. ``position`` (``[3/14]``) and ``run_status`` (a callable
    giving the whole run's elapsed time and ETA) only label the progress."""
    out = sys.stdout if out is None else out  # now, not at import (pytest swaps sys.stdout)
    if examples is None and seconds is None:
        raise ValueError("give examples= or seconds= (the budget of the run)")
    if examples is not None and int(examples) < 1:
        raise ValueError(f"examples={examples}: a property needs at least 1 example")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"seconds={seconds} must be > 0")
    fn, kind = ALL[name]
    tally = Tally(name)
    if impl is not None:
        if not takes_impl(fn):
            out.write(f"{name:32s} not stated for other implementations (no impl argument): not run\n")
            tally.stated = False
            return tally
        missing = not_declared(fn, impl)
        if missing:
            out.write(f"{name:32s} not stated for {type(impl).__name__}: it does not declare "
                      f"{' and '.join(p + '=True' for p in missing)}: not run\n")
            tally.stated = False
            return tally
        theorem = fn
        fn = lambda case: theorem(case, impl=impl)  # noqa: E731
    if kind == "hard":
        from . import hard_case_strategies as H

        strategy = H.hard_traversal_cases()
    elif kind == "closed":
        from . import hard_case_strategies as H

        strategy = H.closed_mesh_cases()
    elif kind == "square":
        from . import hard_case_strategies as H

        strategy = H.square_cases()
    else:
        strategy = S.cases() if kind == "tree" else S.mesh_cases()
    regression = corpus_cases(name) if kind in ("tree", "closed", "square") else []
    t0 = time.time()
    failing = {}
    from .progress import Bar

    bar = Bar(examples if examples is not None else seconds, unit="ex" if examples is not None else "s",
              desc=f"{position} {name}".strip(), file=sys.stderr if out is sys.stdout else out,
              live=None if out is sys.stdout else False)
    last_tick = [t0]

    def body(case):
        if "case" in failing:  # Hypothesis is shrinking a failure
            tally.shrinks += 1
        elif any(case is r for r in regression):
            tally.corpus += 1
            tally.examples += 1
        else:
            tally.generated += 1
            tally.examples += 1
            if examples is not None:
                bar.update(1, postfix=_coverage(tally))
            else:
                now = time.time()
                bar.update(now - last_tick[0], postfix=_coverage(tally))
                last_tick[0] = now
        tally.widths.add(case.width)
        tally.ks.add(case.k)
        tally.shapes.add(getattr(case, "shape", None) or f"mesh:{case.mesh}")
        try:
            fn(case)
        except Exception:
            failing["case"] = case
            raise

    round_ = 0
    while True:
        left = None if examples is None else examples - tally.generated
        if (left is not None and left <= 0) or (seconds is not None and time.time() - t0 >= seconds):
            break
        n = batch if left is None else min(batch, left)
        test = given(strategy)(body)
        for case in regression if round_ == 0 else ():
            test = example(case)(test)
        test = settings(max_examples=n, deadline=None, database=None, derandomize=False,
                        verbosity=Verbosity.quiet,  # the report says what failed, not a dump
                        suppress_health_check=list(HealthCheck),
                        phases=[Phase.explicit, Phase.generate, Phase.shrink])(test)
        test = seed(start_seed * 1_000_003 + round_)(test)
        round_ += 1
        try:
            test()
        except Exception as e:  # AssertionError: the theorem; anything else: the harness itself
            details = str(e) if isinstance(e, AssertionError) else traceback.format_exc()
            case = failing.get("case")
            if case is not None and kind in ("closed", "square") and isinstance(e, AssertionError):
                case, details = one_ray(fn, case, details)
            path = None
            if repro_dir is not None:
                path = _save_repro(case, name, details, repro_dir, impl=impl, seed=start_seed) \
                    if case is not None else _save_text(name, details, repro_dir, seed=start_seed)
            tally.failures.append(report(name, case, details, path, impl=impl, seed=start_seed))
            tally.details.append(details)
            tally.repros.append(path)
            break  # one shrunk failure per theorem is what a user acts on
    bar.close()
    tally.seconds = time.time() - t0
    if tally.examples == 0 and not tally.failures:  # nothing checked is not a pass
        tally.failures.append(f"FAILED {name}: it ran no example (the budget ended before the "
                              "first one, or every generated case was rejected): nothing was checked")
        tally.details.append(tally.failures[-1])
        tally.repros.append(None)
    run = run_status() if run_status is not None else ""
    out.write(f"{position + ' ' if position else ''}{_line(tally, run)}\n")
    out.flush()
    return tally


def _first_disagreement(cap) -> str:
    """``ray 3 of 5 (vertex/outside/aimed/open): R(1) t=0.5 prim=2, F t=0.25 prim=1``: the first
    ray where the two traversals that disagree (:meth:`fuzz.repro.Capture.disagreeing`) differ."""
    from fuzz import repro

    pair = cap.disagreeing()
    if len(pair) != 2:
        return ""
    (ca, a), (cb, b) = pair
    n = len(np.asarray(a.t))
    for i in range(n):
        if repro._differs_on(a, b, i):
            def one(c, r):
                return f"{c.label} t={float(np.asarray(r.t)[i]):.9g} prim={int(np.asarray(r.prim)[i])}"
            return f"ray {i} of {n}: {one(ca, a)}, but {one(cb, b)}"
    return f"{ca.label} and {cb.label} differ in the leaves they visit, hit counts or steps"


OWN = "trail's own kernels"


def report(name, case, details, path, *, impl=None, seed=0) -> str:
    """The paragraph a failure prints: which theorem, which ray, the smallest case found, the
    repro file and how to replay it. Everything else (the whole case, both answers, the full
    message or traceback) is in the repro file."""
    from . import protocol

    who = (protocol.spec_of(impl) or type(impl).__name__) if impl is not None else None
    lines = [f"FAILED {name} ({who or OWN})"
             + (":" if case is not None else ", an error in the harness, not a counterexample:")]
    first = next((ln.strip() for ln in details.strip().splitlines() if ln.strip()), "")
    if case is not None and name in T.REPLAYABLE:
        try:
            from fuzz import repro

            ray = _first_disagreement(repro.capture(case, name, impl=impl))
        except Exception:  # the report never hides the failure
            ray = ""
        if ray and not re.search(r"\bray \d+", first):  # the message names the ray itself
            lines.append(f"  {ray}")
    if first and case is not None:
        lines.append(f"  {first[:240]}")
    elif first:
        lines.append(f"  {details.strip().splitlines()[-1][:200]}")
    if case is not None:
        tris = len(np.asarray(case.triangles)) if hasattr(case, "triangles") else None
        nodes = getattr(getattr(case, "bvh", None), "num_nodes", None)
        where = (f"tree {case.shape}, {nodes} node{'s' * (nodes != 1)}, {tris} triangles"
                 if getattr(case, "shape", None) and nodes is not None
                 else f"mesh {getattr(case, 'mesh', '?')}")
        rays = len(np.asarray(case.origins)) if hasattr(case, "origins") else "?"
        lines.append(f"  smallest case found: width {case.width}, k {case.k}, {where}, {rays} "
                     f"ray{'s' * (rays != 1)}")
    again = f"trail check --property {name} --seed {seed}" + (f" --impl {who}" if who else "")
    if path and str(path).endswith(".json"):
        lines.append(f"  repro file: {path} (the whole case, both answers, the full message)")
        lines.append(f"  replay: trail replay {path}   (run again: {again})")
    elif path:
        lines.append(f"  details: {path} (the case and the full message or traceback)")
        lines.append(f"  run again: {again}")
    else:
        lines.append(f"  run again: {again}")
    return "\n".join(lines)


def corpus_cases(name: str) -> list:
    """The cases of the regression corpus (``fuzz/corpus``, when the fuzz package is present)
    whose theorem is ``name``: :func:`run_theorem` runs them first, as explicit examples, so a
    fault that a stored case once found is found again at once, in any implementation."""
    try:
        from fuzz import repro
    except ImportError:
        return []
    return [r.case for r in map(repro.read, repro.corpus_files()) if r.property == name]


def _save_repro(case, name, message, repro_dir, impl=None, seed=0):
    """A repro file for ``case``: a ``trail replay`` JSON file for the theorems of generated
    trees (:data:`properties.theorems.REPLAYABLE`), else (mesh and hard cases) a text file with
    the case and the full message. Returns its path (None only when nothing could be written)."""
    try:
        from fuzz import repro
    except ImportError:
        repro = None
    if repro is not None and name in T.REPLAYABLE:
        try:
            path = _repro_path(repro_dir, name, ".json")
            return repro.save(case, name, repro.capture(case, name, impl=impl), path,
                              note="trail check failure", error=message, expect="fail", impl=impl)
        except Exception:  # writing a repro must never hide the failure itself: the text file
            pass
    return _save_text(name, f"{case!r}\n\n{message}", repro_dir, seed=seed)


def _repro_path(repro_dir, name, suffix):
    import pathlib

    folder = pathlib.Path(repro_dir)
    folder.mkdir(parents=True, exist_ok=True)
    stem = f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    path, n = folder / f"{stem}{suffix}", 1
    while path.exists():
        path, n = folder / f"{stem}-{n}{suffix}", n + 1
    return path


def _save_text(name, text, repro_dir, seed=0):
    try:
        path = _repro_path(repro_dir, name, ".txt")
        path.write_text(f"trail check failure of {name} (seed {seed}; rerun: trail check --property "
                        f"{name} --seed {seed})\n\n{text}\n")
        return path
    except Exception:
        return None


def table(tallies) -> str:
    rows = [("property", "examples", "widths", "k values", "shapes", "failures", "seconds")]
    for t in tallies:
        rows.append((t.name, str(t.examples) if t.stated else "not stated", str(len(t.widths)),
                     str(len(t.ks)), str(len(t.shapes)),
                     str(len(t.failures)), f"{t.seconds:.0f}"))
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    line = lambda r: "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r))  # noqa: E731
    return "\n".join([line(rows[0]), "  ".join("-" * x for x in w)] + [line(r) for r in rows[1:]])


def add_arguments(p: argparse.ArgumentParser):
    from trail.cli import number

    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--examples", type=number(int, least=1), default=None,
                        help="examples per property, at least 1 (default 100)")
    budget.add_argument("--minutes", type=number(float, above=0), default=None,
                        help="wall-clock budget for all properties (> 0)")
    p.add_argument("--property", action="append", choices=sorted(ALL), help="run only these (repeatable)")
    p.add_argument("--seed", type=int, default=0, help="first seed (runs are reproducible per seed)")
    p.add_argument("--repro-dir", default="fuzz/found", help="where failing cases are written")
    p.add_argument("--impl", default=None, metavar="MODULE:NAME",
                   help="check this implementation of properties.Traversal instead of trail's own "
                        "kernels, e.g. properties.reference:traversal")


def run_from_args(args) -> int:
    from . import protocol

    impl = None
    if getattr(args, "impl", None):
        try:
            impl = protocol.load(args.impl)
        except ValueError as e:
            print(f"trail check: {e}", file=sys.stderr)
            return 2
    names = args.property or list(ALL)
    examples = args.examples if args.examples is not None or args.minutes is not None else 100
    seconds = None if args.minutes is None else args.minutes * 60 / len(names)
    print(f"trail check: {len(names)} properties, "
          + (f"{examples} examples each" if seconds is None else f"{args.minutes} minutes in all")
          + (f", implementation {args.impl}" if impl is not None else ""))
    from .progress import status

    t_run = time.time()
    tallies = []
    for i, n in enumerate(names):
        tallies.append(run_theorem(
            n, examples=examples if seconds is None else None, seconds=seconds,
            start_seed=args.seed, repro_dir=args.repro_dir, impl=impl,
            position=f"[{i + 1}/{len(names)}]",
            run_status=lambda i=i: status(i + 1, len(names), time.time() - t_run, "properties")))
    for t in tallies:
        for f in t.failures:
            print(f"\n{f}")
    print("\n" + table(tallies))
    failed = sum(len(t.failures) for t in tallies)
    print(f"\n{sum(t.examples for t in tallies)} examples, {failed} failures")
    return 1 if failed else 0
