"""The documentation as code: the README's example and the bring-your-own page's example run as
written, the text names no file outside the repository, and it speaks of the project and its
users (what trail is and does), not of how or by whom it was made."""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def blocks(path: pathlib.Path, lang: str) -> list[str]:
    """The fenced code blocks of ``lang`` in a Markdown file, in order."""
    return re.findall(rf"^```{lang}\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def tracked_text() -> list[pathlib.Path]:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode:
        pytest.skip("not a git checkout")
    suffixes = {".py", ".md", ".toml", ".sh", ".c", ".txt", ".cfg", ".json", ".yml", ".yaml", ""}
    return [ROOT / f for f in out.stdout.split() if pathlib.Path(f).suffix in suffixes
            and (ROOT / f).is_file() and not f.startswith("trail/data/")]


def test_readme_example_runs():
    """The README's first Python block (Using it) runs as written, in a fresh process."""
    code = blocks(ROOT / "README.md", "python")[0]
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=600, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr[-3000:]


def test_byo_example_passes_trail_check(tmp_path):
    """docs/byo-traversal.md's first implementation, saved as the file it names, passes
    ``trail check --impl`` (fewer examples than the page's 20, and one property per family)."""
    page = ROOT / "docs" / "byo-traversal.md"
    code = next(b for b in blocks(page, "python") if b.startswith("# mytraversal.py"))
    (tmp_path / "mytraversal.py").write_text(code)
    assert "trail check --impl mytraversal:MyTraversal" in page.read_text()
    cmd = [sys.executable, "-m", "trail.cli", "check", "--impl", "mytraversal:MyTraversal",
           "--examples", "3", "--repro-dir", str(tmp_path / "found"),
           "--property", "closest_hit_bit_identical", "--property", "no_leaf_twice_and_visit_sets"]
    r = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600,
                       env={**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"})
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    assert "0 failures" in r.stdout or "failures: 0" in r.stdout, r.stdout[-2000:]


# an absolute path of some machine: /work/..., /home/..., /tmp/... (not /proc/self/maps, a URL)
MACHINE_PATH = re.compile(r"(?<![\w.:/~-])/(?:" + "|".join(
    ["work", "home", "Users", "root", "check", "mnt", "opt", "tmp", "var/folders"]) + r")/")


def test_no_machine_paths():
    found = []
    for path in tracked_text():
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if MACHINE_PATH.search(line) and path.name != "test_docs.py":
                found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not found, "\n".join(found)


# words that narrate how or by whom the project was made, not what it is
NARRATION = re.compile(r"\b(?:sessions?|engineers'|other engineers|five engineers|scratch timings"
                       r"|not in the repository|issue \d+|this VM is shared)\b", re.I)


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_docs_describe_the_project(path):
    hits = [f"{path.name}:{n}: {line.strip()[:100]}"
            for n, line in enumerate(path.read_text().splitlines(), 1) if NARRATION.search(line)]
    assert not hits, "\n".join(hits)


def test_readme_opens_with_the_folders_and_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 260
    table = text[:text.index("```")]
    for folder in ("trail/", "properties/", "fuzz/", "tests/", "scripts/", "docs/"):
        assert f"`{folder}`" in table, folder
    bash = blocks(ROOT / "README.md", "bash")
    ci = (ROOT / ".ci" / "run").read_text()
    assert bash[1].strip() in ci, (bash[1], "is not what .ci/run runs")
    assert "pip install -e" in bash[0] and "trail check" in bash[0]


def ci_commands() -> list[str]:
    """The commands .ci/run runs, one a line, without its shell plumbing (set, cd, rc, if)."""
    lines = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()]
    return [ln for ln in lines if ln.startswith(("python", ". ", "source "))]


def readme_pytest_commands() -> list[str]:
    """Every ``python -m pytest ...`` the README gives, in a code block or in backticks."""
    text = (ROOT / "README.md").read_text()
    found = re.findall(r"^((?:[A-Z_]+=\S+ )*python -m pytest[^\n`]*)$", text, flags=re.M)
    found += re.findall(r"`((?:[A-Z_]+=\S+ )*python -m pytest[^`]*)`", text)
    return [c.strip() for c in found]


def test_readme_commands_are_what_ci_runs():
    """The README's install and suite commands are .ci/run's, word for word (less pip's
    ``--quiet``), and the suite command is the only pytest line of .ci/run: a user who copies
    them runs what CI runs, with nothing CI sets (CI=true) needed for the same selection."""
    ci = ci_commands()
    bash = blocks(ROOT / "README.md", "bash")
    suite = bash[1].strip()
    assert [c for c in ci if "pytest" in c] == [suite], (ci, suite)
    installs = [c.replace(" --quiet", "") for c in ci if "pip install" in c and "-e" in c]
    assert installs and all(c.replace("python -m pip", "pip") in bash[0] for c in installs), (installs, bash[0])
    assert "CI=" not in suite and "TRAIL_LONG" not in suite


@pytest.mark.parametrize("command", readme_pytest_commands())
def test_readme_pytest_commands_select_tests(command):
    """Each pytest command the README names selects tests that exist (a renamed file or test
    makes its command select nothing, and this fails)."""
    words = command.split()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    while "=" in words[0]:
        key, value = words.pop(0).split("=", 1)
        env[key] = value
    assert words[:3] == ["python", "-m", "pytest"], command
    args = [a for a in words[3:]
            if a not in ("-q", "-n", "auto", "--maxprocesses", "4", "--dist", "worksteal")]
    r = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", *args], cwd=ROOT,
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, (command, r.stdout[-2000:], r.stderr[-2000:])
    assert re.search(r"^(?:[1-9]\d*/\d+|[1-9]\d*) tests? collected", r.stdout, flags=re.M), \
        (command, r.stdout[-1000:])


def test_long_tests_opt_in_without_ci():
    """The plain suite command skips the tests marked ``long`` whether or not CI=true is set;
    TRAIL_LONG=1 runs them. Checked on a real long test (the compiler options' property)."""
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "TRAIL_LONG")}
    env["PYTHONPATH"] = str(ROOT)
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "-m", "long",
           "tests/test_compiler_options.py"]
    for extra in ({}, {"CI": "true"}):
        r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600,
                           env={**env, **extra})
        assert r.returncode == 0 and "1 skipped" in r.stdout and "passed" not in r.stdout, \
            (extra, r.stdout[-2000:])
        assert "TRAIL_LONG=1" in r.stdout, r.stdout[-2000:]
    listed = subprocess.run([*cmd, "--collect-only"], cwd=ROOT, capture_output=True, text=True,
                            timeout=600, env={**env, "TRAIL_LONG": "1"})
    assert "test_property_same_bits_as_xla_defaults" in listed.stdout, listed.stdout[-2000:]


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_docs_are_self_contained(path):
    """A page states what it relies on instead of citing a file outside the repository (the
    algorithm notes of ALGORITHM.md, a ``../shared/`` folder): a user's clone has neither."""
    hits = [f"{path.name}:{n}: {line.strip()[:100]}"
            for n, line in enumerate(path.read_text().splitlines(), 1)
            if "ALGORITHM.md" in line or "../shared/" in line]
    assert not hits, "\n".join(hits)


def test_links_resolve():
    missing = []
    for path in DOCS:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", path.read_text()):
            if "://" in target:
                continue
            if not (path.parent / target).exists():
                missing.append(f"{path.name}: {target}")
    assert not missing, missing


def test_help_opens_with_the_command():
    r = subprocess.run([sys.executable, "-m", "trail.cli", "--help"], capture_output=True,
                       text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert r.returncode == 0, r.stderr
    body = r.stdout.split("\n\n", 1)[1]
    assert body.startswith("The ``trail`` command."), body[:200]
    for sub in ("check", "prove", "fuzz", "replay", "bench", "README.md"):
        assert sub in body, sub
