"""The ``trail`` command.

Checks a wide-BVH traversal (trail's own, or yours through ``--impl MODULE:NAME``) against
its full-stack twin, brute force and Embree, and measures it::

    trail check [--examples N | --minutes M]   every property for a budget, then a coverage table
                                               (the main job; exit 0 only when nothing failed)
    trail prove [--bounds tiny|ci|large]       every small configuration within bounds, not a sample;
                                               the first counterexample is a smallest one
    trail fuzz --minutes M [--workers W]       a long campaign; failures are minimized into
                                               repro files under fuzz/found/
    trail replay FILE                          re-run one repro file and show what differs
    trail bench [MESH]                         rays/s of R(k), F, F+cull and Embree on the same rays,
                                               with their error against a float64 reference

``trail SUBCOMMAND --help`` gives each one's options. README.md at the repository's root says how
to install trail, call it and check your own traversal; docs/ holds one reference page per topic
(docs/prove.md for ``prove``, docs/byo-traversal.md for ``--impl``, docs/performance.md for
``bench``).
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = {
    "check": ("properties.runner", "run every property for a budget and print the coverage table"),
    "bench": ("properties.bench", "benchmark R(k), F, F+cull, Embree and brute force on a mesh"),
    "fuzz": ("fuzz.cli", "a long fuzz campaign over all properties"),
    "replay": ("fuzz.replay_cli", "re-run a repro case file and show the difference"),
    "prove": ("properties.exhaustive", "check every small configuration within bounds (bounded-exhaustive)"),
}


class Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line, ``PROG: error: MESSAGE`` (exit 2),
    without the usage text before it (``--help`` prints that)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def number(kind=int, *, least=None, above=None, most=None):
    """An argparse ``type``: ``kind`` (int or float) at least ``least``, above ``above``, at
    most ``most``; a value outside is a usage error naming it (a budget below 1 example, 0
    minutes ...)."""
    def parse(text):
        try:
            x = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        if least is not None and not x >= least:
            raise argparse.ArgumentTypeError(f"{text} must be >= {least}")
        if above is not None and not x > above:
            raise argparse.ArgumentTypeError(f"{text} must be > {above}")
        if most is not None and not x <= most:
            raise argparse.ArgumentTypeError(f"{text} must be <= {most}")
        return x

    parse.__name__ = kind.__name__  # what argparse names in "invalid ... value"
    return parse


def main(argv=None) -> int:
    parser = Parser(prog="trail", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, (module, help_) in COMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ImportError as e:  # a subcommand whose module is missing says so when used
            modules[name] = e
            sub.add_parser(name, help=f"{help_} (unavailable: {e})")
            continue
        modules[name] = mod
        mod.add_arguments(sub.add_parser(name, help=help_))
    args = parser.parse_args(argv)
    mod = modules[args.command]
    if isinstance(mod, ImportError):
        parser.error(f"trail {args.command} is unavailable: {mod}")
    return int(mod.run_from_args(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
