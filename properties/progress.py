"""Progress of the long commands (``trail check``, ``trail bench``, ``trail fuzz``), through tqdm.

On a terminal each command draws a live tqdm bar (done out of the total, elapsed time, the ETA)
on standard error and prints its own lines above it; in a log (standard error not a terminal)
there is no bar, and each line the command prints carries the same count and ETA as text, so a
log read later says how far the run got and how long the rest would have taken.
"""

from __future__ import annotations

import sys
import time
from typing import Optional

from tqdm import tqdm


def interval(seconds: Optional[float]) -> str:
    """``seconds`` as tqdm writes them (``1:05``, ``2:03:04``); ``?`` when unknown."""
    if seconds is None or seconds != seconds or seconds == float("inf"):
        return "?"
    return tqdm.format_interval(max(0.0, seconds))


def eta(done: float, total: Optional[float], elapsed: float) -> Optional[float]:
    """Seconds left at the rate so far (None before the first step, or without a total)."""
    if not total or done <= 0:
        return None
    return elapsed * (total - done) / done


def status(done: float, total: Optional[float], elapsed: float, unit: str = "") -> str:
    """``3/14 rows, 1:05 elapsed, ETA 4:12``: the count, the time so far and the time left."""
    count = f"{done:g}/{total:g}" if total else f"{done:g}"
    return (f"{count}{' ' + unit if unit else ''}, {interval(elapsed)} elapsed, "
            f"ETA {interval(eta(done, total, elapsed))}")


class Bar:
    """A tqdm bar on a terminal (``file``, default standard error), nothing in a log;
    :meth:`line` prints a line above the bar (standard output) or alone, with the status
    appended when asked."""

    def __init__(self, total: Optional[float], desc: str = "", unit: str = "it",
                 file=None, live: Optional[bool] = None, leave: bool = False):
        self.file = sys.stderr if file is None else file
        self.live = bool(getattr(self.file, "isatty", lambda: False)()) if live is None else live
        self.total, self.unit, self.done = total, unit, 0.0
        self.start = time.time()
        self.bar = tqdm(total=total, desc=desc, unit=unit, file=self.file, leave=leave,
                        dynamic_ncols=True, disable=not self.live, mininterval=0.5)

    @property
    def elapsed(self) -> float:
        return time.time() - self.start

    def update(self, n: float = 1, postfix: Optional[str] = None):
        self.done += n
        if postfix is not None:
            self.bar.set_postfix_str(postfix, refresh=False)
        self.bar.update(n)

    def add_total(self, n: float):
        """More work than first known (bench's hit/miss rows, known once F has run)."""
        if self.total is not None:
            self.total += n
            self.bar.total = self.total
            self.bar.refresh()

    def status(self) -> str:
        return status(self.done, self.total, self.elapsed, self.unit)

    def line(self, text: str, out=None):
        """Print ``text`` (standard output by default) without breaking the live bar."""
        out = sys.stdout if out is None else out
        if self.live:
            self.bar.write(text, file=out)
        else:
            out.write(text + "\n")
            out.flush()

    def close(self):
        self.bar.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
