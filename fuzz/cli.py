"""``trail fuzz``: a long fuzz campaign over every theorem (see :mod:`fuzz.campaign`).

Wired into the ``trail`` command by :func:`add_arguments` and :func:`run_from_args`; also runs
alone as ``python -m fuzz.cli --minutes 30 --workers 2``. Exit status: 0 when no failure was
found and every target ran, 1 when at least one failed (its repro files are listed) or a target
ran no example, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Optional, Sequence

from . import campaign


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``trail fuzz`` options to ``parser`` (a subcommand parser). A budget out of its
    range (0 minutes, -1 workers, 0 examples ...) is a one-line usage error, exit 2."""
    from trail.cli import number

    parser.add_argument("--minutes", type=number(float, above=0), default=10.0,
                        help="wall-clock length of the campaign (default 10)")
    parser.add_argument("--workers", type=number(int, least=0), default=max(1, (os.cpu_count() or 2)),
                        help="worker processes (default: one per CPU; 0 runs in this process)")
    parser.add_argument("--properties", nargs="+", metavar="NAME", default=None,
                        help="theorems to fuzz (default: every one in properties.theorems.THEOREMS)")
    parser.add_argument("--sources", nargs="+", choices=campaign.SOURCES, default=list(campaign.SOURCES),
                        help="case sources: generated trees and/or mutated mesh BVHs (default both)")
    parser.add_argument("--database", default=campaign.DEFAULT_DATABASE,
                        help="Hypothesis example database folder, shared by the workers "
                             f"(default {campaign.DEFAULT_DATABASE}); 'none' for no database")
    parser.add_argument("--out", default=campaign.DEFAULT_OUT,
                        help=f"folder for the repro files of failures (default {campaign.DEFAULT_OUT})")
    parser.add_argument("--seed", type=int, default=None,
                        help="campaign seed (default: random; printed so the run can be repeated)")
    parser.add_argument("--round-seconds", type=number(float, above=0), default=60.0,
                        help="seconds a worker spends on one target before the next (default 60)")
    parser.add_argument("--max-examples", type=number(int, least=1), default=None,
                        help="stop a target after this many examples (default: no limit)")
    parser.add_argument("--shrink-seconds", type=number(float, above=0), default=120.0,
                        help="cap on Hypothesis's shrinking of one failure (default 120)")
    parser.add_argument("--jax-cache", default=campaign.DEFAULT_JAX_CACHE,
                        help="persistent JAX compilation cache of the workers: 'trail' (default: "
                             "trail's own, in the user cache folder; docs/building.md), a folder, "
                             "or 'none' to disable")
    parser.add_argument("--refresh", type=number(float, above=0), default=None,
                        help="seconds between progress views (default 5 on a terminal, 60 otherwise)")
    parser.add_argument("--impl", default=None, metavar="MODULE:NAME",
                        help="fuzz this implementation of properties.Traversal instead of trail's own "
                             "kernels, e.g. properties.reference:traversal")
    parser.add_argument("--summary", default=None,
                        help="write the final summary as JSON here (default OUT/campaign-summary.json)")
    return parser


def run_from_args(args: argparse.Namespace) -> int:
    """Run the campaign the parsed ``args`` describe; returns the exit status."""
    import random

    seed = args.seed if args.seed is not None else random.SystemRandom().randrange(2**31)
    database = None if str(args.database).lower() == "none" else args.database
    jax_cache = (str(args.jax_cache).lower() if str(args.jax_cache).lower() in ("none", "trail")
                 else os.path.abspath(args.jax_cache))
    refresh = args.refresh if args.refresh is not None else (5.0 if sys.stdout.isatty() else 60.0)
    summary = args.summary or os.path.join(args.out, "campaign-summary.json")
    impl = getattr(args, "impl", None)
    if impl is not None:
        from properties import protocol

        try:
            protocol.load(impl)  # fail here, not in every worker
        except ValueError as e:
            print(f"trail fuzz: {e}", file=sys.stderr)
            return 2
    print(f"trail fuzz: seed {seed}, {args.minutes} min, {args.workers} workers, "
          f"properties {args.properties or 'all'}, sources {args.sources}"
          + (f", implementation {impl}" if impl else ""), flush=True)
    try:
        result = campaign.run_campaign(
            minutes=args.minutes, workers=args.workers, properties=args.properties,
            sources=args.sources, database=database, out_dir=args.out, seed=seed,
            round_seconds=args.round_seconds, max_examples=args.max_examples,
            shrink_seconds=args.shrink_seconds, jax_cache=jax_cache, progress=campaign._print,
            refresh=refresh, summary_path=summary, impl=impl)
    except ValueError as e:
        print(f"trail fuzz: {e}", file=sys.stderr)
        return 2
    print(f"summary written to {summary}", flush=True)
    for f in result.failures:
        print(f"FAILURE {f['target']}: {f['signature']}\n  repro: {f['path']}\n  {f['message']}")
    idle = [t for t in result.targets if not result.examples.get(t)]
    for t in idle:  # nothing checked is not a pass
        print(f"NOT RUN {t}: no example ran in the campaign's time (give it more --minutes or "
              f"fewer --properties/--sources)")
    return 1 if result.failures or idle else 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    from trail.cli import Parser

    parser = Parser(prog="trail fuzz", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
