"""Fuzz campaigns: every theorem, for minutes or hours, on several processes.

A campaign runs the theorems of :data:`properties.theorems.THEOREMS` as Hypothesis tests over
two sources of cases (a *target* is a theorem on a source):

- ``generated``: :func:`properties.strategies.cases` (random trees and geometry);
- ``meshes``: :func:`fuzz.mutate.mesh_cases` (BVHs of the embedded meshes, mutated).

Each worker process takes the targets round-robin (each worker starting at a different one),
running each for a *round* of about ``round_seconds`` (the example count adapts to the
target's speed) with a seed of its own, so workers never repeat each other. Hypothesis's
example database is on (a :class:`~hypothesis.database.DirectoryBasedExampleDatabase`,
default ``.hypothesis/examples``, the one plain Hypothesis runs use), shared by all workers:
the first round of a target replays what earlier campaigns (or HypoFuzz, see
``fuzz/README.md``) found, later rounds only look for new failures. The tests are the very
functions of :mod:`fuzz.hypofuzz_targets`, so their database keys are the keys ``pytest`` and
HypoFuzz use for the same tests.

Every failure is shrunk by Hypothesis and written as a repro file (:mod:`fuzz.repro`) into the
output folder (default ``fuzz/found/``), one file per distinct failure (property, source and
failure signature), replaced only by a smaller case. The parent process shows a live view:
examples and examples per second per target, coverage of widths, stack sizes, shapes,
geometries and ray kinds, and the failures so far.

``workers=0`` runs everything in the calling process (what a test does, so that a fault it
plants with monkeypatch is seen).

``impl`` (``trail fuzz --impl MODULE:NAME``) fuzzes another implementation of
:class:`properties.Traversal` instead of trail's own kernels: every worker loads it by that
name, each target's database key includes it, and its repro files record it.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import os
import pathlib
import queue as queue_mod
import sys
import time
import types
from typing import Callable, Iterable, Optional, Sequence

SOURCES = ("generated", "meshes")
DEFAULT_DATABASE = ".hypothesis/examples"
DEFAULT_OUT = "fuzz/found"
DEFAULT_JAX_CACHE = "trail"  # trail's own compilation cache (trail.cache), as import trail sets it

__all__ = ["Campaign", "Failure", "Observer", "Target", "check", "run_campaign", "targets"]


# --------------------------------------------------------------------------------- observing

_OBSERVER: Optional["Observer"] = None


def _k_band(k: int) -> str:
    return str(k) if k < 4 else "4-7" if k < 8 else "8-15" if k < 16 else "16-32"


def behaviours(case, results) -> list:
    """Labels for what the traversals did on ``case`` (from the results the theorem computed
    anyway): the case's width, k band, shape and geometry, and whether R(k) restarted, filled
    its short stack, overflowed the visit record, hit or missed. The traversal runs compiled,
    out of sight of Python coverage; :func:`hypothesis.event` makes these behaviours visible
    to HypoFuzz's coverage guidance (as virtual branches) and to Hypothesis's statistics."""
    from properties.harness import RECORD

    out = [f"width={int(case.width)}", f"k={_k_band(int(case.k))}",
           f"shape={str(case.shape).split('/')[0]}", f"geometry={case.geometry}"]
    seen = set()
    for call, r in results:
        st = r.stats
        if call.get("algorithm") == "restart" and st.restarts is not None and st.max_stack is not None:
            if (st.restarts > 0).any():
                seen.add("R restarted")
            if (st.restarts >= 8).any():
                seen.add("R restarted 8+ times")
            if (st.max_stack >= int(call.get("k", 0))).any() and (st.restarts > 0).any():
                seen.add("R short stack full")
        if (r.n_leaves > RECORD).any():
            seen.add("visit record overflow")
        if call.get("algorithm") == "brute":
            seen.add("a ray hit" if (r.prim >= 0).any() else "every ray missed")
    return out + sorted(seen)


def check(name: str, case, impl=None):
    """Run the theorem ``name`` on ``case`` (what every fuzz target does): report its
    :func:`behaviours` as Hypothesis events, and the example to the campaign's observer when
    one is installed (none under pytest or HypoFuzz). ``impl``: the implementation checked
    (None: trail's own kernels)."""
    import hypothesis

    from properties.theorems import THEOREMS
    from properties import harness, protocol

    obs = _OBSERVER
    results = []
    inner, inner_run = harness.trace, protocol.run

    def recording(bvh, origins, directions, **kw):
        r = inner(bvh, origins, directions, **kw)
        results.append((kw, r))
        return r

    def recording_run(im, bvh, rays, *, k, cull="none", query="closest"):
        r = inner_run(im, bvh, rays, k=k, cull=cull, query=query)
        if im is impl:
            results.append(({"algorithm": "full" if k is None else "restart", "k": k or 0}, r))
        return r

    harness.trace = recording
    if impl is not None:
        protocol.run = recording_run
    t0 = time.perf_counter()
    try:
        out = THEOREMS[name](case) if impl is None else THEOREMS[name](case, impl=impl)
    except Exception as e:
        if obs is not None:
            obs.failed(name, case, e, time.perf_counter() - t0, behaviours(case, results))
        raise
    finally:
        harness.trace = inner
        protocol.run = inner_run
    labels = behaviours(case, results)
    if hypothesis.currently_in_test_context():
        for label in labels:
            hypothesis.event(label)
    if obs is not None:
        obs.passed(name, case, out, time.perf_counter() - t0, labels)
    return out


def _short(kind: str) -> str:
    return str(kind).split("/")[0]


class Observer:
    """Per-process counters: examples and time per target, coverage, failing cases."""

    def __init__(self, on_change: Optional[Callable[["Observer"], None]] = None, every: float = 2.0):
        self.examples = collections.Counter()  # target -> examples run
        self.failing = collections.Counter()  # target -> failing examples (incl. shrinking)
        self.seconds = collections.Counter()  # target -> seconds inside rounds
        self.judged = collections.Counter()  # target -> rays judged (theorem return values)
        self.coverage = {f: collections.Counter()
                         for f in ("width", "k", "shape", "geometry", "rays", "behaviour")}
        self.target = None
        self._mark = time.perf_counter()
        self.failures = {}  # signature -> (case, exception), last one wins (the shrunk one)
        self.on_change = on_change
        self.every = every
        self._last = 0.0

    def start(self, target: str):
        """A round of ``target`` begins: time from now on is its time."""
        self.target = target
        self._mark = time.perf_counter()

    def stop(self):
        """The round ends: book the time since the last example."""
        if self.target is not None:
            self.seconds[self.target] += time.perf_counter() - self._mark
            self._mark = time.perf_counter()

    def _count(self, case, labels=()):
        t = self.target
        now = time.perf_counter()
        self.seconds[t] += now - self._mark  # generation and Hypothesis's own work included
        self._mark = now
        self.examples[t] += 1
        cov = self.coverage
        cov["width"][int(case.width)] += 1
        cov["k"][int(case.k)] += 1
        cov["shape"][str(case.shape).split("/")[0] + ("/crop" if "/crop" in str(case.shape) else "")] += 1
        cov["geometry"][str(case.geometry)] += 1
        for kind in case.ray_kinds:
            cov["rays"][_short(kind)] += 1
        for label in labels:
            if not label.startswith(("width=", "k=", "shape=", "geometry=")):
                cov["behaviour"][label] += 1
        now = time.perf_counter()
        if self.on_change is not None and now - self._last > self.every:
            self._last = now
            self.on_change(self)

    def passed(self, name, case, out, seconds, labels=()):
        self._count(case, labels)
        if isinstance(out, dict) and "judged" in out:
            self.judged[self.target] += int(out["judged"])

    def failed(self, name, case, exc, seconds, labels=()):
        from .repro import failure_signature

        self._count(case, labels)
        self.failing[self.target] += 1
        self.failures[(self.target, failure_signature(exc))] = (case, exc)

    def snapshot(self) -> dict:
        return {"examples": dict(self.examples), "failing": dict(self.failing),
                "seconds": dict(self.seconds), "judged": dict(self.judged),
                "coverage": {f: dict(c) for f, c in self.coverage.items()}}


# --------------------------------------------------------------------------------- targets

@dataclasses.dataclass(frozen=True)
class Target:
    """A theorem on a source of cases."""

    property: str
    source: str  # "generated", "meshes" or "custom"

    @property
    def name(self) -> str:
        return f"{self.property}@{self.source}"


def targets(properties: Optional[Iterable[str]] = None,
            sources: Sequence[str] = SOURCES) -> list:
    """Every (theorem, source) pair, theorems in THEOREMS order."""
    from properties.theorems import THEOREMS

    names = list(THEOREMS) if properties is None else list(properties)
    for n in names:
        if n not in THEOREMS:
            raise ValueError(f"property={n!r} is not one of {sorted(THEOREMS)}")
    for s in sources:
        if s not in SOURCES:
            raise ValueError(f"source={s!r} is not one of {SOURCES}")
    return [Target(n, s) for n in names for s in sources]


def _strategy(source: str):
    from . import hypofuzz_targets as ht

    return {"generated": ht.GENERATED, "meshes": ht.MESHES}[source]


def _make_body(name, impl=None):
    def body(case):
        check(name, case, impl=impl)

    return body


def _inner_function(target: Target, custom_label: str = "", impl=None):
    """The function Hypothesis runs for ``target``: the undecorated body of the matching test
    in :mod:`fuzz.hypofuzz_targets` (so the database key is the same as pytest's and
    HypoFuzz's), or a generic body told apart by its digest for other properties/strategies
    and for other implementations (``impl``, whose MODULE:NAME joins the digest)."""
    from .repro import _spec

    if target.source in SOURCES and impl is None:
        from . import hypofuzz_targets as ht

        fn = getattr(ht, f"test_{target.property}" + ("_meshes" if target.source == "meshes" else ""), None)
        if fn is not None and hasattr(fn, "hypothesis"):
            return fn.hypothesis.inner_test
    body = _make_body(target.property, impl)
    # Hypothesis keys its database by the function's source; this body's source is shared,
    # so add the target to the digest (the attribute Hypothesis's pytest plugin uses for
    # parametrized tests).
    label = custom_label + ("" if impl is None else f":impl={_spec(impl)}")
    body._hypothesis_internal_add_digest = f"trail.fuzz:{target.name}:{label}".encode()
    return body


def _fresh(fn):
    """A copy of ``fn`` (same code, so the same database key) that decorators may mutate."""
    g = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    g.__qualname__, g.__module__, g.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
    g.__kwdefaults__ = fn.__kwdefaults__
    for attr in ("_hypothesis_internal_add_digest",):
        if hasattr(fn, attr):
            setattr(g, attr, getattr(fn, attr))
    return g


@dataclasses.dataclass
class Failure:
    target: str
    property: str
    signature: str
    path: Optional[str]
    new: bool
    message: str
    nodes: int = 0
    triangles: int = 0
    rays: int = 0


def _repro_name(target: Target, signature: str, impl=None) -> str:
    from .repro import _spec

    key = f"{target.name}|{signature}" + ("" if impl is None else f"|{_spec(impl)}")
    h = hashlib.sha1(key.encode()).hexdigest()[:10]
    return f"{target.property}-{target.source}-{h}.json"


def _size(case) -> tuple:
    return (len(case.origins), len(case.triangles), case.bvh.num_nodes)


def _out_folder(out_dir) -> pathlib.Path:
    """Make the output folder, git-ignored by a .gitignore of its own (found failures and
    summaries are working files, not sources; cf. .pytest_cache)."""
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ignore = out_dir / ".gitignore"
    if not ignore.exists():
        ignore.write_text("# created by trail fuzz\n*\n")
    return out_dir


def _write_repro(out_dir: pathlib.Path, target: Target, case, exc, signature: str, note: str,
                 impl=None):
    from . import repro

    _out_folder(out_dir)
    path = out_dir / _repro_name(target, signature, impl)
    new = not path.exists()
    if not new:
        try:
            old = repro.load(path)
            if _size(old) <= _size(case):
                return path, False
        except Exception:  # noqa: BLE001 - an unreadable old file is replaced
            pass
    cap = repro.capture(case, target.property, impl=impl)
    extra = "" if cap.error is not None else " It did NOT fail again when re-run for capture (flaky?)."
    repro.save(case, target.property, cap, path, note=note + extra,
               found_with="trail fuzz campaign (the traversal as installed)",
               error=str(exc) if cap.error is None else None, impl=impl)
    return path, new


def run_round(target: Target, *, examples: int, seed: int, database, out_dir, observer: Observer,
              reuse: bool = True, shrink_seconds: Optional[float] = None, strategy=None,
              note: str = "", impl=None) -> list:
    """Run ``target`` for up to ``examples`` examples of ``impl`` (None: trail's kernels);
    write a repro for every failure. Returns the :class:`Failure` list (empty when every
    example passed)."""
    import hypothesis
    from hypothesis import HealthCheck, Phase, Verbosity, given, settings
    from hypothesis.internal.conjecture import engine

    strat = _strategy(target.source) if strategy is None else strategy
    inner = _inner_function(target, custom_label="" if strategy is None else repr(strategy)[:200],
                            impl=impl)
    phases = [Phase.explicit, Phase.generate, Phase.target, Phase.shrink]
    if reuse:
        phases.insert(1, Phase.reuse)
    s = settings(database=database, max_examples=max(1, int(examples)), deadline=None,
                 suppress_health_check=list(HealthCheck), phases=phases, print_blob=False,
                 verbosity=Verbosity.quiet, report_multiple_bugs=True, derandomize=False)
    test = hypothesis.seed(seed)(s(given(case=strat)(_fresh(inner))))
    observer.start(target.name)
    before = dict(observer.failures)
    old_limit = engine.MAX_SHRINKING_SECONDS
    if shrink_seconds is not None:
        engine.MAX_SHRINKING_SECONDS = shrink_seconds  # Hypothesis has no public knob for this
    error = None
    try:
        test()
    except Exception as e:  # noqa: BLE001 - failures are what we are here for
        error = e
    finally:
        engine.MAX_SHRINKING_SECONDS = old_limit
        observer.stop()
    if error is None:
        return []
    out = []
    found = {key: v for key, v in observer.failures.items() if key[0] == target.name}
    seen = [key for key in found if key not in before or before[key] is not found[key]]
    for key in seen:
        case, exc = found[key]
        sig = key[1]
        path, new = _write_repro(pathlib.Path(out_dir), target, case, exc, sig,
                                 note=f"{note}found by trail fuzz on {target.source} cases "
                                      f"(seed {seed}), shrunk by Hypothesis; {sig}.", impl=impl)
        msg = str(exc).split("\nwidth=")[0][:300]
        out.append(Failure(target.name, target.property, sig, str(path), new, msg,
                           nodes=_nodes_of(case), triangles=len(case.triangles), rays=len(case.origins)))
    if not seen and isinstance(error, hypothesis.errors.Unsatisfiable):
        return []  # every example was rejected (a mutation broke the depth limit): nothing found
    if not seen:  # the strategy itself failed: no case to write
        out.append(Failure(target.name, target.property, f"{type(error).__name__} outside the property",
                           None, True, str(error)[:300]))
    return out


def _nodes_of(case) -> int:
    from trail.topology import node_count

    return node_count(case.tree)


# --------------------------------------------------------------------------------- workers

def _round_seed(seed: int, worker: int, rnd: int, target: Target) -> int:
    h = hashlib.sha256(f"{seed}|{worker}|{rnd}|{target.name}".encode()).digest()
    return int.from_bytes(h[:8], "little") >> 1


def _setup_jax(jax_cache: Optional[str]):
    """None or "trail": the compilation cache ``import trail`` turned on (trail.cache) stands;
    "none": JAX's persistent cache off in this process; else the folder to use."""
    if not jax_cache or jax_cache == "trail":
        return
    import jax

    if jax_cache == "none":
        jax.config.update("jax_enable_compilation_cache", False)
        return
    pathlib.Path(jax_cache).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(jax_cache))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _database(path):
    if path is None:
        return None
    if not isinstance(path, (str, os.PathLike)):
        return path  # an ExampleDatabase already
    from hypothesis.database import DirectoryBasedExampleDatabase

    return DirectoryBasedExampleDatabase(str(path))


def _work(worker: int, config: dict, emit: Callable, should_stop: Callable[[], bool]):
    """One worker's loop (in a child process, or in-process for workers=0)."""
    global _OBSERVER
    tlist = [Target(*t) for t in config["targets"]]
    obs = Observer(on_change=lambda o: emit(("stats", worker, o.snapshot())))
    _OBSERVER = obs
    db = _database(config["database"])
    deadline = config["deadline"]
    impl = config.get("impl_object")
    if impl is None and config.get("impl") is not None:
        from .repro import _implementation

        impl = _implementation(config["impl"])
    per_target = collections.Counter()
    rate = {}
    round_s = config["round_seconds"]
    rnd = 0
    try:
        i = worker % len(tlist)
        while not should_stop():
            now = time.time()
            left = None if deadline is None else deadline - now
            if left is not None and left <= 1:
                break
            t = tlist[i % len(tlist)]
            i += 1
            if config.get("max_examples") is not None:
                remaining = config["max_examples"] - obs.examples[t.name]
                if remaining <= 0:
                    if all(obs.examples[x.name] >= config["max_examples"] for x in tlist):
                        break
                    continue
            budget = round_s if left is None else min(round_s, left)
            n = int(max(config["min_round"], min(1000, rate.get(t.name, 0.5) * budget)))
            if config.get("max_examples") is not None:
                n = min(n, remaining)
            before_n, before_s = obs.examples[t.name], obs.seconds[t.name]
            fails = run_round(t, examples=n, seed=_round_seed(config["seed"], worker, rnd, t),
                              database=db, out_dir=config["out_dir"], observer=obs,
                              reuse=per_target[t.name] == 0, shrink_seconds=config["shrink_seconds"],
                              strategy=config.get("strategy"), note=f"worker {worker}: ", impl=impl)
            per_target[t.name] += 1
            rnd += 1
            dn, ds = obs.examples[t.name] - before_n, obs.seconds[t.name] - before_s
            if ds > 0 and dn > 0:
                rate[t.name] = dn / ds
            emit(("stats", worker, obs.snapshot()))
            for f in fails:
                emit(("failure", worker, dataclasses.asdict(f)))
            if fails and config.get("stop_on_failure"):
                break
    finally:
        _OBSERVER = None
        emit(("done", worker, obs.snapshot()))


def _worker_main(worker: int, config: dict, q, stop):  # pragma: no cover - a child process
    try:
        _setup_jax(config.get("jax_cache"))
        _work(worker, config, q.put, stop.is_set)
    except KeyboardInterrupt:
        q.put(("done", worker, None))
    except BaseException as e:  # noqa: BLE001 - tell the parent, then die
        import traceback

        q.put(("crash", worker, "".join(traceback.format_exception(e))))
        q.put(("done", worker, None))


# --------------------------------------------------------------------------------- the campaign

@dataclasses.dataclass
class Campaign:
    """What a campaign did: per-target totals, coverage, failures, its settings."""

    targets: list
    examples: dict
    seconds: dict
    failing: dict
    judged: dict
    coverage: dict
    failures: list
    wall_seconds: float
    workers: int
    settings: dict

    def rates(self) -> dict:
        """Examples per second per target, per worker-second spent on it."""
        return {t: (self.examples.get(t, 0) / self.seconds[t]) if self.seconds.get(t) else 0.0
                for t in self.targets}

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["rates"] = self.rates()
        return d


def _merge(snaps: dict) -> dict:
    tot = {"examples": collections.Counter(), "failing": collections.Counter(),
           "seconds": collections.Counter(), "judged": collections.Counter(),
           "coverage": collections.defaultdict(collections.Counter)}
    for s in snaps.values():
        if not s:
            continue
        for f in ("examples", "failing", "seconds", "judged"):
            tot[f].update(s[f])
        for f, c in s["coverage"].items():
            tot["coverage"][f].update(c)
    return tot


def _hist(c: collections.Counter, universe=None) -> str:
    keys = sorted(c, key=lambda x: (isinstance(x, str), x))
    body = " ".join(f"{k}:{c[k]}" for k in keys)
    if universe is not None:
        body += f"  ({sum(1 for u in universe if c.get(u))}/{len(universe)} seen)"
    return body


def progress_line(tot: dict, tlist: list, *, elapsed: float, total: Optional[float],
                  max_examples: Optional[int] = None) -> str:
    """``progress [######......] 40%  2:00 elapsed, ETA 3:00  (1,234 examples)``: how far the
    campaign is, by time (``--minutes``) or, with only ``--max-examples``, by examples of every
    target; the ETA is the time left at the rate so far."""
    from properties.progress import eta, interval

    allx = sum(tot["examples"].values())
    if total:
        frac, left = min(elapsed / total, 1.0), max(total - elapsed, 0.0)
    elif max_examples:
        goal = max_examples * max(len(tlist), 1)
        done = sum(min(tot["examples"].get(t.name, 0), max_examples) for t in tlist)
        frac, left = min(done / goal, 1.0), eta(done, goal, elapsed)
    else:
        frac, left = None, None
    if frac is None:
        return f"progress {interval(elapsed)} elapsed  ({allx:,} examples)"
    bar = "#" * int(24 * frac) + "." * (24 - int(24 * frac))
    return (f"progress [{bar}] {100 * frac:3.0f}%  {interval(elapsed)} elapsed, ETA {interval(left)}"
            f"  ({allx:,} examples)")


def render(tot: dict, tlist: list, failures: list, *, elapsed: float, total: Optional[float],
           workers: int, out_dir, database, max_examples: Optional[int] = None) -> str:
    """The live view, as plain text."""
    from trail.bvh import MAX_WIDTH, MIN_WIDTH
    from trail.restart import MAX_STACK

    lines = [f"trail fuzz: {elapsed / 60:6.1f} min" + (f" of {total / 60:.1f}" if total else "")
             + f", {workers or 1} worker{'s' if workers > 1 else ''} ({'processes' if workers else 'in-process'}),"
             f" database {database}, repros -> {out_dir}",
             progress_line(tot, tlist, elapsed=elapsed, total=total, max_examples=max_examples),
             f"{'target':<46} {'examples':>9} {'ex/s':>7} {'judged':>8} {'failing':>8}"]
    for t in tlist:
        n = tot["examples"].get(t.name, 0)
        s = tot["seconds"].get(t.name, 0.0)
        lines.append(f"{t.name:<46} {n:>9} {n / s if s else 0:>7.2f} {tot['judged'].get(t.name, 0):>8} "
                     f"{tot['failing'].get(t.name, 0):>8}")
    allx = sum(tot["examples"].values())
    lines.append(f"{'all':<46} {allx:>9} {allx / elapsed if elapsed else 0:>7.2f}  (wall-clock rate)")
    cov = tot["coverage"]
    lines.append(f"widths    {_hist(cov['width'], range(MIN_WIDTH, MAX_WIDTH + 1))}")
    kc = cov["k"]
    bands = collections.Counter()
    for k, c in kc.items():
        bands[("0", "1", "2", "3")[k] if k < 4 else "4-7" if k < 8 else "8-15" if k < 16 else "16-32"] += c
    lines.append(f"k         {' '.join(f'{b}:{bands[b]}' for b in ('0', '1', '2', '3', '4-7', '8-15', '16-32'))}"
                 f"  ({sum(1 for k in range(MAX_STACK + 1) if kc.get(k))}/{MAX_STACK + 1} values seen)")
    lines.append(f"shapes    {_hist(cov['shape'])}")
    lines.append(f"geometry  {_hist(cov['geometry'])}")
    lines.append(f"rays      {_hist(cov['rays'])}")
    lines.append(f"behaviour {_hist(cov['behaviour'])}  (examples)")
    if failures:
        lines.append(f"failures: {len(failures)}")
        for f in failures:
            lines.append(f"  {f['target']}: {f['signature']} -> {f['path']}"
                         f" ({f['rays']} rays, {f['triangles']} triangles, {f['nodes']} nodes)"
                         f"{'' if f['new'] else ' (known)'}")
            lines.append(f"    {f['message'].splitlines()[0][:160] if f['message'] else ''}")
    else:
        lines.append("failures: none so far")
    return "\n".join(lines)


def run_campaign(*, minutes: Optional[float] = None, workers: int = 1, properties=None,
                 sources: Sequence[str] = SOURCES, strategy=None, database=DEFAULT_DATABASE,
                 out_dir=DEFAULT_OUT, seed: int = 0, round_seconds: float = 60.0,
                 min_round: int = 5, max_examples: Optional[int] = None,
                 shrink_seconds: Optional[float] = None, stop_on_failure: bool = False,
                 jax_cache: Optional[str] = None, progress: Optional[Callable[[str], None]] = None,
                 refresh: float = 10.0, summary_path=None, impl=None) -> Campaign:
    """Run a campaign; return its :class:`Campaign` summary.

    ``minutes`` (None: until ``max_examples`` per target are done); ``workers`` processes
    (0: in this process); ``properties`` (default all of THEOREMS) and ``sources`` give the
    targets; ``strategy`` replaces the sources' strategies by one strategy of Cases (one
    target per property, source "custom"); ``database`` a path, an ExampleDatabase or None;
    ``out_dir`` gets the repro files; ``seed`` makes the run reproducible (with workers=0 and
    ``max_examples``, exactly); ``round_seconds`` per target before moving on; ``min_round``
    the fewest examples of a round; ``shrink_seconds`` caps Hypothesis's shrinking of one
    failure (its default is 300 s); ``stop_on_failure`` ends the campaign after the first
    failing round; ``jax_cache`` the persistent compilation cache of the campaign's processes
    (None or "trail": trail's own, :mod:`trail.cache`; "none": off; else a folder);
    ``progress`` receives the live view every ``refresh`` seconds (and at the end);
    ``summary_path`` gets the summary as JSON; ``impl`` is the implementation fuzzed (a
    :class:`properties.Traversal` or its MODULE:NAME; None: trail's own kernels; worker
    processes load it by name, so an object must be reachable as MODULE:NAME)."""
    if minutes is None and max_examples is None:
        raise ValueError("give minutes, max_examples or both: a campaign needs an end")
    if workers < 0:
        raise ValueError(f"workers={workers} must be >= 0 (0 runs in this process)")
    for name, value, ok, rule in (
            ("minutes", minutes, minutes is None or minutes > 0, "> 0"),
            ("max_examples", max_examples, max_examples is None or max_examples >= 1, ">= 1"),
            ("round_seconds", round_seconds, round_seconds > 0, "> 0"),
            ("shrink_seconds", shrink_seconds, shrink_seconds is None or shrink_seconds > 0, "> 0"),
            ("refresh", refresh, refresh > 0, "> 0")):
        if not ok:
            raise ValueError(f"{name}={value} must be {rule}")
    from .repro import _spec

    impl_spec = _spec(impl)  # ValueError when no MODULE:NAME reloads it
    if strategy is None:
        tlist = targets(properties, sources)
    else:
        tlist = [Target(t.property, "custom") for t in targets(properties, SOURCES[:1])]
    start = time.time()
    deadline = None if minutes is None else start + 60.0 * minutes
    config = {"targets": [dataclasses.astuple(t) for t in tlist],
              "database": str(database) if isinstance(database, (str, os.PathLike)) else None,
              "deadline": deadline, "seed": int(seed), "round_seconds": float(round_seconds),
              "min_round": int(min_round), "max_examples": max_examples,
              "shrink_seconds": shrink_seconds, "out_dir": str(out_dir),
              "stop_on_failure": stop_on_failure, "jax_cache": jax_cache, "impl": impl_spec}
    snaps, failures = {}, []
    show = progress or (lambda text: None)
    last = [0.0]

    def view(force=False):
        now = time.time()
        if force or now - last[0] >= refresh:
            last[0] = now
            if summary_path is not None:  # a stopped campaign keeps what it found so far
                _write_partial(summary_path, out_dir, _merge(snaps), failures, elapsed=now - start,
                               tlist=tlist)
            show(render(_merge(snaps), tlist, failures, elapsed=now - start,
                        total=None if minutes is None else 60.0 * minutes, workers=workers,
                        out_dir=out_dir, database=database, max_examples=max_examples))

    def handle(msg):
        kind, w, payload = msg
        if kind in ("stats", "done") and payload is not None:
            snaps[w] = payload
        elif kind == "failure":
            failures.append(payload)
            view(force=True)
        elif kind == "crash":
            show(f"worker {w} crashed:\n{payload}")
        view()

    if workers == 0:
        config["database"] = database if not isinstance(database, (str, os.PathLike)) else str(database)
        config["strategy"] = strategy
        config["impl_object"] = None if isinstance(impl, str) or impl_spec is None else impl
        _setup_jax(jax_cache)
        _work(0, config, handle, lambda: False)
    else:
        if strategy is not None:
            raise ValueError("a custom strategy runs only in-process (workers=0)")
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # never fork a process that may hold JAX threads
        q, stop = ctx.Queue(), ctx.Event()
        procs = [ctx.Process(target=_worker_main, args=(w, config, q, stop), daemon=True,
                             name=f"trail-fuzz-{w}") for w in range(workers)]
        for p in procs:
            p.start()
        done = set()
        try:
            while len(done) < workers:
                try:
                    msg = q.get(timeout=1.0)
                except queue_mod.Empty:
                    if not any(p.is_alive() for p in procs):
                        break
                    view()
                    if deadline is not None and time.time() > deadline + 600:
                        show("workers overran the deadline by 10 minutes: stopping them")
                        break
                    continue
                if msg[0] == "done":
                    done.add(msg[1])
                handle(msg)
        except KeyboardInterrupt:
            show("interrupted: asking the workers to stop after their current round")
            stop.set()
            t_end = time.time() + 30
            while len(done) < workers and time.time() < t_end:
                try:
                    msg = q.get(timeout=1.0)
                except queue_mod.Empty:
                    continue
                if msg[0] == "done":
                    done.add(msg[1])
                handle(msg)
        finally:
            stop.set()
            for p in procs:
                p.join(timeout=5)
                if p.is_alive():
                    p.terminate()
    view(force=True)
    tot = _merge(snaps)
    result = Campaign(targets=[t.name for t in tlist], examples=dict(tot["examples"]),
                      seconds=dict(tot["seconds"]), failing=dict(tot["failing"]),
                      judged=dict(tot["judged"]),
                      coverage={f: {str(k): v for k, v in c.items()} for f, c in tot["coverage"].items()},
                      failures=failures, wall_seconds=time.time() - start, workers=workers,
                      settings={k: v for k, v in config.items() if k not in ("strategy", "impl_object")}
                      | {"database": str(database)})
    if summary_path is not None:
        if pathlib.Path(summary_path).resolve().parent == pathlib.Path(out_dir).resolve():
            _out_folder(out_dir)
        pathlib.Path(summary_path).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(summary_path).write_text(json.dumps({**result.to_json(), "complete": True},
                                                         indent=1, default=str))
    return result


def _write_partial(summary_path, out_dir, tot: dict, failures: list, *, elapsed: float, tlist):
    """The summary so far, ``"complete": false`` (the finished campaign rewrites it), replaced
    atomically: a campaign stopped at any point leaves its counts and failures on disk."""
    path = pathlib.Path(summary_path)
    if path.resolve().parent == pathlib.Path(out_dir).resolve():
        _out_folder(out_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {"complete": False, "wall_seconds": elapsed, "targets": [t.name for t in tlist],
            "examples": dict(tot["examples"]), "failing": dict(tot["failing"]),
            "judged": dict(tot["judged"]), "failures": failures}
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(body, indent=1, default=str))
    os.replace(tmp, path)


def _print(text: str):  # pragma: no cover - the CLI's default view
    if sys.stdout.isatty():
        sys.stdout.write("\x1b[2J\x1b[H" + text + "\n")
    else:
        sys.stdout.write(text + "\n\n")
    sys.stdout.flush()
