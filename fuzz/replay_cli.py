"""``trail replay FILE...``: re-run repro files against the current traversal and show, ray by
ray, the stored answers beside today's (see :func:`fuzz.repro.replay`), against the
implementation each file records (``--impl MODULE:NAME`` overrides it). Exit 0 when every
file's property holds, 1 when one fails, 2 when a file cannot be replayed."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("paths", nargs="*", help="repro files (default: every fuzz/corpus/*.json)")
    parser.add_argument("--impl", default=None, metavar="MODULE:NAME",
                        help="replay against this implementation instead of the one each file records")
    return parser


def run_from_args(args: argparse.Namespace) -> int:
    """Replay each file; exit 0 when every one passes, 1 when one fails, 2 when one cannot be
    replayed (unreadable, not a repro file, or its implementation does not load: one line each,
    naming the file and the problem)."""
    from . import repro

    bad = unreadable = 0
    paths = args.paths or repro.corpus_files()
    for path in paths:
        try:
            ok, report = repro.replay(path, impl=getattr(args, "impl", None))
        except ValueError as e:
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            print(f"trail replay: {msg if msg.startswith(str(path)) else f'{path}: {msg}'}",
                  file=sys.stderr)
            unreadable += 1
            continue
        print(report, end="\n\n")
        bad += not ok
    print(f"{len(paths) - bad - unreadable} passed, {bad} failed"
          + (f", {unreadable} not replayed" if unreadable else ""))
    return 2 if unreadable else 1 if bad else 0
