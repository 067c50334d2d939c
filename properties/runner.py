"""`trail check`: run every theorem for a budget and report what was covered.

Each theorem is run by Hypothesis in batches until its share of the budget (``--examples N``
examples, or ``--minutes M`` of wall time split evenly) is spent, the regression corpus's cases
of that theorem first (``fuzz/corpus``: every case there once found a fault); a progress bar per theorem
shows examples, failures and coverage. The closing table gives, per theorem, the examples run,
the distinct widths, stack sizes and tree shapes covered, and the failures. A failure is printed
as the shrunk reproduction (tree, rays, k and both answers, pasteable into a test) and, when
the fuzz package is present, written as a repro file. Exit status 0 only when nothing failed;
a property that ran no example (a budget spent before the first) counts as failed, and a
budget below one example is a usage error (exit 2).

``--impl MODULE:NAME`` checks another implementation of :class:`properties.Traversal`
(default: trail's own kernels); its repro files record it, and ``trail replay`` runs them
against it. A theorem that takes no ``impl`` argument is reported as not stated for it (not
run, and not a failure).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import traceback

from hypothesis import HealthCheck, Phase, example, given, seed, settings

from . import derivatives as D
from . import strategies as S
from . import theorems as T

ALL = {**{n: (f, "tree") for n, f in T.THEOREMS.items()},
       **{n: (f, "tree") for n, f in D.THEOREMS.items()},
       **{n: (f, "mesh") for n, f in T.MESH_THEOREMS.items()},
       **{n: (f, "hard") for n, f in T.HARD_THEOREMS.items()},
       **{n: (f, "closed") for n, f in T.CLOSED_MESH_THEOREMS.items()}}


@dataclasses.dataclass
class Tally:
    name: str
    examples: int = 0
    widths: set = dataclasses.field(default_factory=set)
    ks: set = dataclasses.field(default_factory=set)
    shapes: set = dataclasses.field(default_factory=set)
    failures: list = dataclasses.field(default_factory=list)
    seconds: float = 0.0
    stated: bool = True  # False: the theorem is not stated for the implementation checked


def _bar(t: Tally, done: float, width: int = 24) -> str:
    full = int(width * min(done, 1.0))
    return (f"\r{t.name:32s} [{'#' * full}{'.' * (width - full)}] {t.examples:6d} ex "
            f"N:{len(t.widths):2d} k:{len(t.ks):2d} shapes:{len(t.shapes)} fail:{len(t.failures)}")


def takes_impl(fn) -> bool:
    """Whether a theorem function accepts ``impl`` (is stated for any implementation)."""
    import inspect

    return "impl" in inspect.signature(fn).parameters


def run_theorem(name: str, *, examples: int | None, seconds: float | None, batch: int = 25,
                start_seed: int = 0, out=None, repro_dir=None, impl=None) -> Tally:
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
        theorem = fn
        fn = lambda case: theorem(case, impl=impl)  # noqa: E731
    if kind == "hard":
        from . import hard_case_strategies as H

        strategy = H.hard_traversal_cases()
    elif kind == "closed":
        from . import hard_case_strategies as H

        strategy = H.closed_mesh_cases()
    else:
        strategy = S.cases() if kind == "tree" else S.mesh_cases()
    regression = corpus_cases(name) if kind in ("tree", "closed") else []
    t0 = time.time()
    failing = {}

    def body(case):
        tally.examples += 1
        tally.widths.add(case.width)
        tally.ks.add(case.k)
        tally.shapes.add(getattr(case, "shape", None) or f"mesh:{case.mesh}")
        try:
            fn(case)
        except AssertionError:
            failing["case"] = case
            raise

    round_ = 0
    while True:
        left = None if examples is None else examples - tally.examples
        if (left is not None and left <= 0) or (seconds is not None and time.time() - t0 >= seconds):
            break
        n = batch if left is None else min(batch, left)
        test = given(strategy)(body)
        for case in regression if round_ == 0 else ():
            test = example(case)(test)
        test = settings(max_examples=n, deadline=None, database=None, derandomize=False,
                        suppress_health_check=list(HealthCheck),
                        phases=[Phase.explicit, Phase.generate, Phase.shrink])(test)
        test = seed(start_seed * 1_000_003 + round_)(test)
        round_ += 1
        try:
            test()
        except AssertionError as e:
            tally.failures.append(str(e))
            case = failing.get("case")
            if case is not None and repro_dir is not None:
                path = _save_repro(case, name, str(e), repro_dir, impl=impl)
                if path:
                    tally.failures[-1] += f"\n(repro written to {path})"
            break  # one shrunk failure per theorem is what a user acts on
        except Exception:  # an error in the harness itself is a failure too
            tally.failures.append(traceback.format_exc())
            break
        finally:
            if out.isatty():  # a live bar on a terminal; one line per property in a log
                done = (tally.examples / examples) if examples else ((time.time() - t0) / seconds)
                out.write(_bar(tally, done))
                out.flush()
    tally.seconds = time.time() - t0
    if tally.examples == 0 and not tally.failures:  # nothing checked is not a pass
        tally.failures.append(f"{name} ran no example (the budget ended before the first one, or "
                              "every generated case was rejected): nothing was checked")
    out.write(_bar(tally, 1.0).lstrip("\r") if not out.isatty() else _bar(tally, 1.0))
    out.write(f"  {tally.seconds:6.1f}s\n")
    return tally


def corpus_cases(name: str) -> list:
    """The cases of the regression corpus (``fuzz/corpus``, when the fuzz package is present)
    whose theorem is ``name``: :func:`run_theorem` runs them first, as explicit examples, so a
    fault that a stored case once found is found again at once, in any implementation."""
    try:
        from fuzz import repro
    except ImportError:
        return []
    return [r.case for r in map(repro.read, repro.corpus_files()) if r.property == name]


def _save_repro(case, name, message, repro_dir, impl=None):
    try:
        from fuzz import repro
    except ImportError:
        return None
    if name not in T.REPLAYABLE:  # repro files hold generated trees (mesh cases print their rays)
        return None
    try:
        import pathlib
        import time as _t

        folder = pathlib.Path(repro_dir)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{name}-{_t.strftime('%Y%m%d-%H%M%S')}.json"
        return repro.save(case, name, repro.capture(case, name, impl=impl), path,
                          note="trail check failure", error=message, expect="fail", impl=impl)
    except Exception:  # writing a repro must never hide the failure itself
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
    tallies = [run_theorem(n, examples=examples if seconds is None else None, seconds=seconds,
                           start_seed=args.seed, repro_dir=args.repro_dir, impl=impl) for n in names]
    for t in tallies:
        for f in t.failures:
            print(f"\nFAILED {t.name}:\n{f}")
    print("\n" + table(tallies))
    failed = sum(len(t.failures) for t in tallies)
    print(f"\n{sum(t.examples for t in tallies)} examples, {failed} failures")
    return 1 if failed else 0
