"""What the long commands show and keep while they run: ``trail check``'s progress line (the
budget counts generated examples; corpus cases and shrinking are shown apart) and its failure
paragraph (theorem, ray, smallest case, repro file, replay command; the details in the file),
``trail bench``'s rows out of the total with an ETA, written as they come so that a stopped run
keeps them, and ``trail fuzz``'s progress line."""

from __future__ import annotations

import csv
import io
import json
import os
import pathlib
import signal
import subprocess
import sys
import time
import types

from fuzz import campaign
from properties import harness, progress, runner

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_status_and_eta():
    assert progress.status(3, 12, 30.0, "rows") == "3/12 rows, 00:30 elapsed, ETA 01:30"
    assert progress.status(0, 12, 5.0) == "0/12, 00:05 elapsed, ETA ?"
    assert progress.eta(1, None, 3.0) is None


def test_fuzz_progress_line():
    tlist = [types.SimpleNamespace(name="a@generated"), types.SimpleNamespace(name="b@generated")]
    tot = {"examples": {"a@generated": 30, "b@generated": 10}}
    line = campaign.progress_line(tot, tlist, elapsed=60.0, total=240.0)
    assert "25%" in line and "01:00 elapsed, ETA 03:00" in line and "(40 examples)" in line
    line = campaign.progress_line(tot, tlist, elapsed=60.0, total=None, max_examples=20)
    assert "75%" in line and "ETA 00:20" in line  # 30 of 40 counted (a's budget is 20)


def test_check_counts_the_budget_in_generated_examples():
    """``--examples 1`` runs one generated example, after the theorem's corpus cases (shown apart:
    the line once said 27 examples for a budget of 25)."""
    out = io.StringIO()
    corpus = len(runner.corpus_cases("closest_hit_bit_identical"))
    assert corpus >= 1
    t = runner.run_theorem("closest_hit_bit_identical", examples=1, seconds=None, out=out,
                           position="[1/1]", run_status=lambda: "run 00:01 elapsed, ETA 00:00")
    assert t.generated == 1 and t.corpus == corpus and t.examples == 1 + corpus and not t.failures, t
    line = out.getvalue().strip()
    assert line.startswith("[1/1] closest_hit_bit_identical"), line
    assert f"    1 ex +{corpus} corpus  widths:" in line, line
    assert "fail:0" in line and "(run 00:01 elapsed, ETA 00:00)" in line, line


def test_check_reports_a_failure_in_a_short_paragraph(tmp_path):
    """A planted fault (tests/mutants.py) that the corpus's first case of the theorem catches:
    the report is a few lines naming the theorem, the ray, the smallest case, the repro file and
    the replay command; the case and the full message are in the file, which replays the
    failure while the fault is planted."""
    import mutants
    from fuzz import repro

    out = io.StringIO()
    with harness.compiled_as("wrong_level_on_pop"), mutants.MUTANTS["wrong_level_on_pop"]():
        t = runner.run_theorem("closest_hit_bit_identical", examples=1, seconds=None, out=out,
                               repro_dir=tmp_path)
        assert len(t.failures) == 1 and t.repros[0] is not None
        path = pathlib.Path(t.repros[0])
        passed, _ = repro.replay(path)
    assert not passed
    text = t.failures[0]
    lines = text.splitlines()
    assert len(lines) <= 7 and all(len(ln) <= 260 for ln in lines), text
    assert lines[0] == "FAILED closest_hit_bit_identical (trail's own kernels):", text
    assert "ray 0" in text and "smallest case found: width 2, k 0" in text, text
    assert f"trail replay {path}" in text and path.exists() and path.parent == tmp_path
    assert "np.array" not in text and "Traceback" not in text  # the case stays in the file
    rec = json.loads(path.read_text())
    assert rec["property"] == "closest_hit_bit_identical" and "triangles = np.array" in rec["error"]
    assert "+1 corpus" in out.getvalue() and " 0 ex" in out.getvalue(), out.getvalue()


def test_a_stopped_bench_keeps_its_rows(tmp_path):
    """``trail bench`` prints each row with rows done out of the total and an ETA, appends it to
    the CSV at once and rewrites the JSON; interrupted after its second row, the CSV and the JSON
    (``"complete": false``) hold the rows done."""
    cmd = [sys.executable, "-m", "trail.cli", "bench", "box", "--rays", "64", "--ks", "0",
           "--kinds", "camera", "--no-variants", "--no-stats", "--accuracy-rays", "0",
           "--no-plots", "--repeats", "1", "--brute-rays", "64", "--out-dir", str(tmp_path)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    js, table = tmp_path / "bench-box-w6.json", tmp_path / "bench-box-w6.csv"
    deadline = time.time() + 600
    while p.poll() is None and time.time() < deadline and (
            not table.exists() or len(table.read_text().splitlines()) < 3):
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    data = json.loads(js.read_text())
    with open(table) as fh:
        rows = list(csv.DictReader(fh))
    camera = data["kinds"]["camera"]["rows"]
    assert len(camera) >= 2 and [r["row"] for r in rows] == list(camera), (rows, camera.keys())
    for r in rows:  # the CSV's numbers are the JSON's
        kind = data["kinds"].get(r["kind"], {}).get("rows", {})
        if r["row"] in kind:
            assert float(r["rays_per_s"]) == kind[r["row"]]["rays_per_s"], r
    if p.returncode != 0:  # stopped before the end (the usual case): the JSON says so
        assert data["complete"] is False
    first = next(ln for ln in out.splitlines() if ln.startswith("[bench] camera"))
    total = int(first.split(" rows, ")[0].rsplit("/", 1)[1])
    assert "[1/" in first and " elapsed, ETA " in first and total > len(rows) or p.returncode == 0, first
