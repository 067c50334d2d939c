"""JAX's persistent compilation cache for trail's programs: a compile is paid once per machine,
not once per process.

``import trail`` turns it on (:func:`enable`), in a folder of the user's cache directory:

- ``$TRAIL_COMPILATION_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/trail/jax``, else
  ``~/.cache/trail/jax`` (``~/Library/Caches/trail/jax`` on macOS,
  ``%LOCALAPPDATA%\\trail\\jax`` on Windows);
- ``TRAIL_COMPILATION_CACHE=0`` (or ``false``, ``no``, ``off``) leaves JAX's cache off;
- a cache the user configured already (``jax_compilation_cache_dir`` or
  ``JAX_COMPILATION_CACHE_DIR``, or ``jax_enable_compilation_cache`` off) is left as it is.

JAX's cache is one per process: once on, it also keeps the user's own programs that take longer
than :data:`MIN_COMPILE_SECONDS` to compile. The folder is bounded (:data:`MAX_BYTES`, least
recently used entries go first; JAX's file lock, the ``filelock`` package, serializes processes
that share it) and safe to delete at any time. A hit saves XLA's compile, not JAX's trace of the
Python, which every process still pays (docs/building.md, "The compilation cache").

An entry's key is a hash of the program's HLO (without source locations), the compile options,
the backend and the jax and jaxlib versions: a program that differs in any operation (a planted
fault, another stack size or bucket shape, a changed kernel) has another key and is compiled
afresh, and a hit is the executable of the very program asked for.
"""

from __future__ import annotations

import os
import pathlib
import sys
from typing import Optional

OFF = ("0", "false", "no", "off")
MIN_COMPILE_SECONDS = 0.5  # programs quicker to compile than this are not worth a disk entry
MAX_BYTES = 4 << 30  # least recently used entries are evicted past this

_enabled: Optional[str] = None  # the folder trail turned the cache on in, if it did


def default_folder() -> pathlib.Path:
    """Where trail keeps compiled programs: ``$TRAIL_COMPILATION_CACHE_DIR``, or the platform's
    user cache directory (``$XDG_CACHE_HOME`` or ``~/.cache`` on Linux) / ``trail/jax``."""
    override = os.environ.get("TRAIL_COMPILATION_CACHE_DIR")
    if override:
        return pathlib.Path(override).expanduser()
    if sys.platform == "win32":
        base = pathlib.Path(os.environ.get("LOCALAPPDATA") or pathlib.Path.home() / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = pathlib.Path.home() / "Library" / "Caches"
    else:
        base = pathlib.Path(os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache")
    return base / "trail" / "jax"


def wanted() -> bool:
    """False when ``TRAIL_COMPILATION_CACHE`` says off."""
    return os.environ.get("TRAIL_COMPILATION_CACHE", "1").strip().lower() not in OFF


def enable() -> Optional[str]:
    """Turn JAX's persistent compilation cache on in :func:`default_folder`, unless the user
    turned it off (``TRAIL_COMPILATION_CACHE=0``) or configured JAX's cache already. Returns the
    folder in use (trail's or the user's), or None when the cache is off."""
    global _enabled
    import jax

    user = jax.config.jax_compilation_cache_dir
    if user or not jax.config.jax_enable_compilation_cache:
        return user or None  # the user's choice stands
    if not wanted():
        return None
    folder = default_folder()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: compile every time, as without the cache
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    if "JAX_COMPILATION_CACHE_MAX_SIZE" not in os.environ and _has_filelock():
        # a bound needs JAX's file lock, which also serializes the reads and writes of processes
        # sharing the folder (pytest-xdist workers); without filelock the folder is unbounded and
        # a half-written entry read by another process is a warning and a compile, never a result
        jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    _enabled = str(folder)
    return _enabled


def _has_filelock() -> bool:
    try:
        import filelock  # noqa: F401
    except ImportError:
        return False
    return True


def folder() -> Optional[str]:
    """The persistent cache folder JAX uses now (trail's or the user's), or None."""
    import jax

    return jax.config.jax_compilation_cache_dir if jax.config.jax_enable_compilation_cache else None
