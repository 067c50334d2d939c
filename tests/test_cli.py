"""The trail command on bad input: one line on stderr naming the argument or file and the
problem, and exit status 2, for every subcommand (a table of cases, one id each); and a run
that checked nothing fails (exit 1) instead of passing."""

from __future__ import annotations

import json
import pathlib

import pytest

from trail.cli import main

BAD_ARGUMENTS = [
    ("check-examples-0", ["check", "--examples", "0"], "argument --examples: 0 must be >= 1"),
    ("check-examples-negative", ["check", "--examples", "-3"], "argument --examples: -3 must be >= 1"),
    ("check-examples-not-a-number", ["check", "--examples", "ten"], "'ten' is not an integer"),
    ("check-minutes-0", ["check", "--minutes", "0"], "argument --minutes: 0 must be > 0"),
    ("check-minutes-nan", ["check", "--minutes", "nan"], "argument --minutes: nan must be > 0"),
    ("check-both-budgets", ["check", "--examples", "3", "--minutes", "1"], "not allowed with argument"),
    ("check-unknown-property", ["check", "--property", "nope"], "argument --property: invalid choice: 'nope'"),
    ("check-impl-missing", ["check", "--impl", "no_such_module_xyz:X"], "cannot import no_such_module_xyz"),
    ("fuzz-minutes-0", ["fuzz", "--minutes", "0"], "argument --minutes: 0 must be > 0"),
    ("fuzz-workers-negative", ["fuzz", "--workers", "-1"], "argument --workers: -1 must be >= 0"),
    ("fuzz-max-examples-0", ["fuzz", "--max-examples", "0"], "argument --max-examples: 0 must be >= 1"),
    ("fuzz-round-seconds-0", ["fuzz", "--round-seconds", "0"], "argument --round-seconds: 0 must be > 0"),
    ("fuzz-shrink-seconds-negative", ["fuzz", "--shrink-seconds", "-1"], "argument --shrink-seconds: -1 must be > 0"),
    ("fuzz-refresh-0", ["fuzz", "--refresh", "0"], "argument --refresh: 0 must be > 0"),
    ("fuzz-impl-missing", ["fuzz", "--impl", "no_such_module_xyz:X", "--minutes", "1"], "cannot import"),
    ("prove-limit-0", ["prove", "--limit", "0"], "argument --limit: 0 must be >= 1"),
    ("prove-limit-negative", ["prove", "--limit", "-5"], "argument --limit: -5 must be >= 1"),
    ("prove-workers-0", ["prove", "--workers", "0"], "argument --workers: 0 must be >= 1"),
    ("prove-chunk-0", ["prove", "--chunk", "0"], "argument --chunk: 0 must be >= 1"),
    ("prove-unknown-bounds", ["prove", "--bounds", "huge"], "argument --bounds: invalid choice: 'huge'"),
    ("prove-bound-out-of-range", ["prove", "--max-depth", "9"], "max_depth=9 is outside 1...6"),
    ("prove-bounds-crossed", ["prove", "--min-width", "3", "--max-width", "2"],
     "min_width=3 is larger than max_width=2"),
    ("prove-impl-missing", ["prove", "--impl", "no_such_module_xyz:X"], "cannot import no_such_module_xyz"),
    ("bench-rays-0", ["bench", "--rays", "0"], "argument --rays: 0 must be >= 1"),
    ("bench-repeats-0", ["bench", "--repeats", "0"], "argument --repeats: 0 must be >= 1"),
    ("bench-width-17", ["bench", "--width", "17"], "argument --width: 17 must be <= 16"),
    ("no-command", [], "the following arguments are required"),
]


def _fails_in_one_line(argv, capsys) -> str:
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's usage errors
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2, (rc, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("argv,message", [c[1:] for c in BAD_ARGUMENTS], ids=[c[0] for c in BAD_ARGUMENTS])
def test_bad_arguments_are_one_line_usage_errors(argv, message, capsys):
    line = _fails_in_one_line(argv, capsys)
    assert message in line, line
    assert line.startswith("trail"), line  # which command refused it


def _repro(tmp_path):
    """A valid repro file for the reference implementation (no compile to replay it), to break
    in each way below."""
    from fuzz import repro
    from properties.strategies import Case
    from trail.topology import from_topology

    import numpy as np

    tris = np.array([[[0, 0, 1], [1, 0, 1], [0, 1, 1]], [[0, 0, 2], [1, 0, 2], [0, 1, 2]]], np.float32)
    tree = [(0,), (1,)]
    case = Case(width=2, k=0, tree=tree, triangles=tris, slack=0.0, shape="hand", geometry="hand",
                origins=np.float32([[0.2, 0.2, 0]]), directions=np.float32([[0, 0, 1]]),
                tmin=np.zeros(1, np.float32), tmax=np.full(1, np.inf, np.float32), ray_kinds=("hand",),
                bvh=from_topology(tree, tris, width=2))
    return json.loads(repro.save(case, "terminates_within_bound", None, tmp_path / "ok.json",
                                 impl="properties.reference:traversal").read_text())


BAD_FILES = [
    ("missing", None, "cannot read it (No such file or directory)"),
    ("not-json", "{", "not JSON"),
    ("not-an-object", "[1, 2]", "not a repro file (a JSON list, expected an object)"),
    ("wrong-format", lambda r: {**r, "format": "other"}, "format='other', expected 'trail-repro'"),
    ("newer-version", lambda r: {**r, "version": 99}, "newer than this reader"),
    ("no-case", lambda r: {k: v for k, v in r.items() if k != "case"}, "no field 'case'"),
    ("bad-tree", lambda r: {**r, "case": {**r["case"], "tree": [{"leaf": "x"}, None]}}, "not a valid repro file"),
    ("unknown-property", lambda r: {**r, "property": "nope"}, "property='nope' is not one of"),
    ("impl-missing", lambda r: {**r, "impl": "no_such_module_xyz:X"}, "cannot import no_such_module_xyz"),
]


@pytest.mark.parametrize("content,message", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES])
def test_replay_of_a_bad_file_is_one_line_naming_it(content, message, tmp_path, capsys):
    path = tmp_path / "bad.json"
    if content is not None:
        path.write_text(json.dumps(content(_repro(tmp_path))) if callable(content) else content)
    line = _fails_in_one_line(["replay", str(path)], capsys)
    assert line.startswith(f"trail replay: {path}: ") and message in line, line


def test_replay_goes_on_after_a_bad_file(tmp_path, capsys):
    good = tmp_path / "good.json"
    good.write_text(json.dumps(_repro(tmp_path)))
    (tmp_path / "bad.json").write_text("{")
    assert main(["replay", str(tmp_path / "bad.json"), str(good)]) == 2
    out = capsys.readouterr()
    assert "1 passed, 0 failed, 1 not replayed" in out.out and out.err.count("\n") == 1


def test_a_check_that_ran_no_example_fails(capsys):
    from properties import runner

    # a budget spent before the first example: nothing checked is a failure, not a pass
    assert main(["check", "--minutes", "1e-9", "--property", "terminates_within_bound"]) == 1
    assert "ran no example" in capsys.readouterr().out
    with pytest.raises(ValueError, match="examples=0: a property needs at least 1 example"):
        runner.run_theorem("terminates_within_bound", examples=0, seconds=None)


def test_a_fuzz_target_that_ran_no_example_fails(tmp_path, capsys):
    rc = main(["fuzz", "--minutes", "1e-9", "--workers", "0", "--properties", "terminates_within_bound",
               "--sources", "generated", "--database", "none", "--jax-cache", "none", "--out", str(tmp_path)])
    assert rc == 1 and "NOT RUN terminates_within_bound@generated" in capsys.readouterr().out


def test_the_readmes_first_command_exits_0(tmp_path):
    """The README's main job, `trail check --examples 25`, as a user runs it (the installed
    `trail` command, a fresh process), every property in the command's own mode, with fewer
    examples: exit status 0, every property in its table, no failure."""
    import re
    import shutil
    import subprocess
    import sys

    from properties import runner

    readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert "trail check --examples 25" in readme  # the command this test stands for
    exe = shutil.which("trail") or shutil.which("trail", path=str(pathlib.Path(sys.executable).parent))
    assert exe, "the `trail` command is not installed (pip install -e .)"
    out = subprocess.run([exe, "check", "--examples", "2", "--seed", "1"], capture_output=True,
                         text=True, timeout=1500)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-4000:]
    for name in runner.ALL:
        assert re.search(rf"^{name}\s", out.stdout, re.M), f"{name} missing from the table"
    assert re.search(r"\b0 failures\b", out.stdout), out.stdout[-2000:]
