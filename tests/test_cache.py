"""JAX's persistent compilation cache as ``import trail`` sets it up (trail.cache): a fresh
process loads the programs an earlier one compiled, a program that differs (a planted fault) is
compiled afresh and not served from the cache, processes that share the folder at once (pytest-xdist
workers) all get right answers, and TRAIL_COMPILATION_CACHE=0 turns it off. Each check runs real
processes on a folder of its own."""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest

from fuzz import campaign
from trail import cache

ROOT = pathlib.Path(__file__).resolve().parents[1]

# One small program (box, width 4, R(1), 256 diffuse rays in lockstep), its answer's bits, and
# what JAX's cache did for it; PLANT names a fault of tests/mutants.py to plant first.
CHILD = r"""
import hashlib, json, os, sys
sys.path.insert(0, os.path.join(os.environ["TRAIL_ROOT"], "tests"))
import numpy as np
from jax._src import monitoring
events = []
monitoring.register_event_listener(lambda e, **k: events.append(e))
import trail
from trail import cache
from properties import bench
v, f = trail.load("box")
bvh = trail.build(v, f, width=4)
rs = bench.make_rays(v, f, "diffuse", 256, seed=0)
o, d = rs.origins.astype(np.float32), rs.directions.astype(np.float32)
events.clear()
plant = os.environ.get("PLANT")
if os.environ.get("TRACE") == "0":  # only where the cache is
    print(json.dumps({"folder": cache.folder()}))
    sys.exit(0)
if plant:
    import mutants
    with mutants.MUTANTS[plant]():
        t = np.asarray(trail.closest_hit(bvh, o, d, stack_size=1, lanes=0).t)
else:
    t = np.asarray(trail.closest_hit(bvh, o, d, stack_size=1, lanes=0).t)
print(json.dumps({"folder": cache.folder(), "bits": hashlib.sha256(t.tobytes()).hexdigest(),
                  "hits": events.count("/jax/compilation_cache/cache_hits"),
                  "misses": events.count("/jax/compilation_cache/cache_misses")}))
"""


def child(folder, **env) -> dict:
    base = {k: v for k, v in os.environ.items()
            if not k.startswith(("TRAIL_COMPILATION_CACHE", "JAX_COMPILATION_CACHE", "JAX_PERSISTENT"))}
    env = {**base, "PYTHONPATH": str(ROOT), "TRAIL_ROOT": str(ROOT),
           "TRAIL_COMPILATION_CACHE_DIR": str(folder),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", **env}  # the small program is kept too
    r = subprocess.run([sys.executable, "-c", CHILD], env=env, cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "persistent compilation cache" not in r.stderr.lower(), r.stderr[-3000:]  # no read error
    return json.loads(r.stdout.strip().splitlines()[-1])


def entries(folder) -> list:
    return sorted(p.name for p in pathlib.Path(folder).glob("*-cache"))


def test_a_planted_fault_is_compiled_afresh(tmp_path):
    """A fresh process loads the program an earlier one compiled, with the same bits. The cache
    holds the clean program; a process that plants a fault (monkeypatches a kernel
    function, as tests/mutants.py does) traces another program, which has another key: it is
    compiled, not served from the cache, and the fault shows in its answer. The clean program
    is still served to the next process, with the clean bits."""
    clean = child(tmp_path)
    assert clean["folder"] == str(tmp_path) and clean["hits"] == 0 and clean["misses"] >= 1
    before = entries(tmp_path)
    assert before, "the compiled program was not written"
    planted = child(tmp_path, PLANT="wrong_level_on_pop")
    assert planted["hits"] == 0 and planted["misses"] >= 1, planted
    assert planted["bits"] != clean["bits"], "the planted fault was served the clean program"
    assert len(entries(tmp_path)) > len(before), "the faulty program has no entry of its own"
    again = child(tmp_path)
    assert again["hits"] >= 1 and again["misses"] == 0, again  # the program came from the folder
    assert again["bits"] == clean["bits"]


def test_processes_sharing_the_folder_at_once(tmp_path):
    """Two processes start on an empty folder at the same time (as pytest-xdist workers do):
    each gets the right bits, none reports an unreadable entry, and a third loads the program."""
    env = {**{k: v for k, v in os.environ.items()
              if not k.startswith(("TRAIL_COMPILATION_CACHE", "JAX_COMPILATION_CACHE", "JAX_PERSISTENT"))},
           "PYTHONPATH": str(ROOT), "TRAIL_ROOT": str(ROOT), "TRAIL_COMPILATION_CACHE_DIR": str(tmp_path),
           "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    procs = [subprocess.Popen([sys.executable, "-c", CHILD], env=env, cwd=ROOT, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE) for _ in range(2)]
    results = []
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-3000:]
        assert "persistent compilation cache" not in err.lower(), err[-3000:]
        results.append(json.loads(out.strip().splitlines()[-1]))
    assert len({r["bits"] for r in results}) == 1
    assert len(entries(tmp_path)) == 1  # one program, one entry, whoever wrote it
    late = child(tmp_path)
    assert late["hits"] >= 1 and late["bits"] == results[0]["bits"]


def test_off_switch(tmp_path):
    assert child(tmp_path, TRAIL_COMPILATION_CACHE="0", TRACE="0")["folder"] is None
    assert child(tmp_path, TRACE="0")["folder"] == str(tmp_path)


def test_a_cache_the_user_configured_stands(tmp_path):
    mine = tmp_path / "mine"
    r = child(tmp_path / "trail", JAX_COMPILATION_CACHE_DIR=str(mine), TRACE="0")
    assert r["folder"] == str(mine)


def test_on_when_jax_compiled_before_import_trail(tmp_path):
    """A process that compiled a program before ``import trail`` still writes trail's programs
    to the folder: JAX builds its cache at the first compile that finds a folder set."""
    code = ("import jax, jax.numpy as jnp; jax.jit(lambda x: x * 2)(jnp.ones(3)).block_until_ready(); "
            "import trail; from jax._src import compilation_cache as cc; "
            "jax.jit(lambda x: jnp.sin(x) + 1)(jnp.ones(5)).block_until_ready(); "
            "print(cc.is_cache_used(jax.devices()[0].client))")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TRAIL_COMPILATION_CACHE", "JAX_"))}
    env.update(PYTHONPATH=str(ROOT), TRAIL_COMPILATION_CACHE_DIR=str(tmp_path),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    r = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "True" and entries(tmp_path), (r.stdout, entries(tmp_path))


def test_fuzz_campaigns_use_trails_cache(tmp_path):
    """``trail fuzz --jax-cache``: "trail" (the default) keeps the folder import trail chose,
    "none" turns JAX's cache off, a folder replaces it (fuzz.campaign._setup_jax, in a fresh
    process as each worker is)."""
    code = ("import sys, trail; from fuzz import campaign; from trail import cache; "
            "campaign._setup_jax(sys.argv[1]); print(cache.folder())")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TRAIL_COMPILATION_CACHE", "JAX_"))}
    env.update(PYTHONPATH=str(ROOT), TRAIL_COMPILATION_CACHE_DIR=str(tmp_path / "trail"))
    got = {}
    for arg in ("trail", "none", str(tmp_path / "mine")):
        r = subprocess.run([sys.executable, "-c", code, arg], env=env, cwd=ROOT, capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        got[arg] = r.stdout.strip().splitlines()[-1]
    assert got == {"trail": str(tmp_path / "trail"), "none": "None", str(tmp_path / "mine"): str(tmp_path / "mine")}
    assert campaign.DEFAULT_JAX_CACHE == "trail"


@pytest.mark.parametrize("platform,env,want", [
    ("linux", {"XDG_CACHE_HOME": "/x/cache"}, "/x/cache/trail/jax"),
    ("linux", {}, "~/.cache/trail/jax"),
    ("darwin", {}, "~/Library/Caches/trail/jax"),
    ("linux", {"TRAIL_COMPILATION_CACHE_DIR": "~/elsewhere"}, "~/elsewhere"),
])
def test_default_folder(monkeypatch, platform, env, want):
    for k in ("XDG_CACHE_HOME", "TRAIL_COMPILATION_CACHE_DIR"):
        monkeypatch.delenv(k, raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setattr(sys, "platform", platform)
    assert cache.default_folder() == pathlib.Path(want).expanduser()


@pytest.mark.parametrize("value,on", [("0", False), ("off", False), ("False", False), ("1", True), ("", True)])
def test_wanted(monkeypatch, value, on):
    monkeypatch.setenv("TRAIL_COMPILATION_CACHE", value)
    assert cache.wanted() is on
