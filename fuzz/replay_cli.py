"""``trail replay FILE...``: re-run repro files against the current traversal and show, ray by
ray, the stored answers beside today's (see :func:`fuzz.repro.replay`). Exit 0 when every
file's property holds."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("paths", nargs="*", help="repro files (default: every fuzz/corpus/*.json)")
    return parser


def run_from_args(args: argparse.Namespace) -> int:
    from . import repro

    bad = 0
    paths = args.paths or repro.corpus_files()
    for path in paths:
        ok, report = repro.replay(path)
        print(report, end="\n\n")
        bad += not ok
    print(f"{len(paths) - bad} passed, {bad} failed")
    return 1 if bad else 0
