"""Smoke runs of every ``hcbf eval`` command with tiny sizes, the table3.json schema,
determinism across worker counts, atomic output and clean interruption."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from hcbf.cli import main

REPO = Path(__file__).resolve().parents[2]


def _eval(*args: str) -> int:
    return main(["eval", *args])


def _files(d: Path) -> set[str]:
    return {p.name for p in d.iterdir()} if d.exists() else set()


def test_table3_schema_and_determinism_across_jobs(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert _eval("table3", "--seeds", "2", "--duration", "1", "--jobs", "2", "--out", str(a)) == 0
    assert _eval("table3", "--seeds", "2", "--duration", "1", "--jobs", "1", "--out", str(b)) == 0
    assert {"table3.json", "table3.csv", "table3.md", "table3.png"} <= _files(a)
    data = json.loads((a / "table3.json").read_text())
    assert set(data) == {"rows", "summary"}
    rows = data["rows"]
    methods = ("cbf", "hcbf", "lexicographic")
    assert len(rows) == 3 * 2 * len(methods)
    for r in rows:
        assert set(r) == {"scenario", "method", "seed", "rmse", "d_min", "delta_max", "violated", "d_centre",
                          "red_violated_feasible"}
        assert r["scenario"] in ("easy", "medium", "hard") and r["method"] in methods
        # a centre distance is at least the surface distance plus the two radii
        assert all(r["d_centre"][o] >= r["d_min"][o] for o in r["d_min"])
        assert isinstance(r["red_violated_feasible"], int) and r["red_violated_feasible"] >= 0
        assert isinstance(r["seed"], int) and isinstance(r["rmse"], float)
        assert set(r["d_min"]) == {"red", "blue", "green"}
        assert set(r["delta_max"]) == {"blue", "green"}
        assert set(r["violated"]) == {"red", "blue", "green"}
        assert all(isinstance(v, bool) for v in r["violated"].values())
    assert {(r["scenario"], r["method"], r["seed"]) for r in rows} == {
        (s, m, k) for s in ("easy", "medium", "hard") for m in methods for k in (0, 1)}
    summ = data["summary"]["by_scenario"]
    v = summ["hard"]["hcbf"]["violation"]["red"]
    assert 0.0 <= v["ci"][0] <= v["rate"] <= v["ci"][1] <= 1.0
    assert {"mean", "median"} <= set(summ["all"]["cbf"]["rmse"])
    # deterministic given the seeds, whatever the number of worker processes
    assert json.loads((b / "table3.json").read_text())["rows"] == rows
    md = (a / "table3.md").read_text()
    assert "| seed |" in md and "Wilson" in md and "Beside the paper" in md and "Issue 12 targets" in md
    assert (a / "table3.csv").read_text().count("\n") == 1 + len(rows)


def test_table1_and_fig10_smoke(tmp_path):
    out = tmp_path / "o"
    assert _eval("table1", "--runs", "1", "--duration", "1", "--jobs", "1", "--out", str(out)) == 0
    assert _eval("fig10", "--runs", "1", "--duration", "1", "--jobs", "1", "--out", str(out)) == 0
    assert {"table1.json", "table1.csv", "table1.md", "table1.png", "fig10.json", "fig10.csv", "fig10.md",
            "fig10.png"} <= _files(out)
    t1 = json.loads((out / "table1.json").read_text())
    assert [r["trajectory"] for r in t1["rows"]] == ["pick_place", "circle_xy", "circle_yz", "square"]
    for r in t1["rows"]:
        assert {"head_d_rel", "head_v_rel", "hand_d_rel", "hand_v_rel", "delta_max"} <= set(r)
        assert r["delta_max"] >= 0.0
    assert set(t1["paper"]) == {"pick_place", "circle_xy", "circle_yz", "square"}
    f10 = json.loads((out / "fig10.json").read_text())
    assert f10["runs"] == 4
    for part in ("head", "hand"):
        assert f10["parts"][part]["points"] == 4 * 100
        assert f10["parts"][part]["hull_area_all"] >= f10["parts"][part]["hull_area_roi"] >= 0.0


def test_fig11_panels_show_the_papers_behaviour(tmp_path):
    """Default Fig. 11 set-up: equidistant without relaxation, closer to green when relaxed,
    a 0.6 cap keeps green clear, a high cap lets it collide, red never violated."""
    out = tmp_path / "o"
    assert _eval("fig11", "--jobs", "1", "--out", str(out)) == 0
    data = json.loads((out / "fig11.json").read_text())
    assert all(data["claims"].values()), data["claims"]
    assert set(data["panels"]) == {"no_relaxation", "relaxed", "capped", "high_cap"}
    assert data["panels"]["capped"]["delta_max"] <= 0.6 + 1e-6
    assert (out / "fig11.png").stat().st_size < 300_000


def test_coverage_smoke(tmp_path):
    out = tmp_path / "o"
    assert _eval("coverage", "--samples", "20", "--jobs", "1", "--out", str(out)) == 0
    data = json.loads((out / "coverage.json").read_text())
    for per_box in data["summary"].values():
        for v in per_box.values():
            # red rows are a subset of all rows: hierarchical infeasible implies plain infeasible
            assert v["hierarchical_infeasible"]["count"] <= v["plain_infeasible"]["count"]
            assert v["plain_infeasible"]["n"] == 20
    assert "coverage.png" in _files(out)


def test_timeseries_smoke(tmp_path):
    out = tmp_path / "o"
    assert _eval("timeseries", "--duration", "1", "--jobs", "1", "--out", str(out)) == 0
    assert {"timeseries.json", "timeseries.csv", "timeseries.md", "timeseries_distances.png",
            "timeseries_velocities.png", "timeseries_positions.png"} <= _files(out)
    s = json.loads((out / "timeseries.json").read_text())["summary"]
    assert len(s["max_joint_deviation"]) == 7 and sorted(s["joints_by_deviation"]) == list(range(1, 8))


def test_all_writes_report_figures_and_data(tmp_path):
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump({
        "jobs": 1,
        "report": {"table3_seeds": 2},  # the larger Table 3 sample of the report (default 100)
        "table3": {"seeds": 1, "duration": 0.5},
        "table1": {"runs": 1, "duration": 0.5},
        "fig10": {"runs_per_trajectory": 1},
        "fig11": {"duration": 0.5},
        "coverage": {"samples": 10},
        "timeseries": {"duration": 0.5},
        "scenarios": {"seeds": 1, "duration": 0.5, "names": ["squeeze"]},
        "fidelity": {"seeds": 1, "gammas": [1.0]},
        "fast_hand": {"speeds": [1.5], "latencies": [0.1], "stop_x": [0.45], "braking": [True]},
    }))
    out = tmp_path / "docs"
    assert _eval("all", "--config", str(cfg), "--out", str(out)) == 0
    text = (out / "results.md").read_text()
    for needle in ("Which claims reproduce", "Table 3", "Table 1", "Fig. 10", "Fig. 11", "coverage", "Why our numbers",
                   "Hierarchy: plain CBF, weighted (paper) and lexicographic", "The services' default mode",
                   "Scenarios of our own", "Baseline gamma sweep", "Equal radii", "secondary stage",
                   "old margin rule vs reaction-time margin", "Table 1's runs with every method"):
        assert needle in text
    assert "Table 3 over 2 seeds" in text
    pngs = {p.name for p in (out / "figures").glob("*.png")}
    assert {"table3.png", "table3_2seeds.png", "table1.png", "fig10.png", "fig11.png", "coverage.png", "timeseries_distances.png",
            "timeseries_velocities.png", "timeseries_positions.png"} <= pngs
    for p in (out / "figures").glob("*.png"):
        assert p.stat().st_size < 300_000, p
        assert f"figures/{p.name}" in text
    assert {"table3.json", "table3_2seeds.json", "table1.json", "fig10.json", "fig11.json", "coverage.json",
            "timeseries.json", "scenarios.json", "fidelity.json", "fast_hand.json"} <= _files(out / "data")
    # the default-size table is the first seeds of the larger run
    small = json.loads((out / "data" / "table3.json").read_text())["rows"]
    large = json.loads((out / "data" / "table3_2seeds.json").read_text())["rows"]
    assert small == [r for r in large if r["seed"] < 1]
    assert not [p for p in out.rglob(".*")]  # no temporary files left behind


def test_config_errors_and_unknown_sections(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"tabel3": {"seeds": 1}}))
    assert _eval("table3", "--config", str(bad), "--out", str(tmp_path / "o")) == 2
    assert "unknown section" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit):
        _eval("table3", "--seeds", "0")


def test_keyboard_interrupt_leaves_no_files(tmp_path, monkeypatch):
    from hcbf.eval import suite

    def boom(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(suite, "compute", boom)
    out = tmp_path / "o"
    assert _eval("table3", "--seeds", "1", "--out", str(out)) == 130
    assert _files(out) == set()


def test_ctrl_c_stops_workers_cleanly(tmp_path):
    """SIGINT to a running parallel table3: exit code 130, no output files, no stray workers."""
    out = tmp_path / "o"
    cfg = tmp_path / "two.yaml"  # the paper's two methods: 120 runs, as before the third mode existed
    cfg.write_text(yaml.safe_dump({"table3": {"methods": ["cbf", "hcbf"]}}))
    proc = subprocess.Popen(  # -X faulthandler: a hang is diagnosed with its stacks (below)
        [sys.executable, "-X", "faulthandler", "-m", "hcbf.cli", "eval", "table3", "--seeds", "20", "--jobs", "2",
         "--config", str(cfg), "--out", str(out)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        seen = ""
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            seen += line
            if "table3 runs" in line and "/120" in line and not line.lstrip().startswith("[....."):
                break  # at least one run finished: the pool is up and working
            if not line and proc.poll() is not None:
                break
        assert proc.poll() is None, seen
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole group
        try:
            rc = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            # Still running: the failure says where (every thread's stack, from faulthandler).
            group = subprocess.run(["ps", "-o", "pid,stat,wchan:32,args", "-g", str(proc.pid)],
                                   capture_output=True, text=True).stdout
            proc.send_signal(signal.SIGABRT)
            try:
                _, err = proc.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                err = "(no stack dump)"
            pytest.fail(f"hcbf eval did not stop within 30 s of SIGINT\n{group}\n{err[-8000:]}")
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert rc == 130
    assert _files(out) == set()
    # the spawned workers (and multiprocessing's resource tracker) leave with the parent
    left: list[str] = []
    for _ in range(50):
        left = subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()
        if not left:
            break
        time.sleep(0.1)
    info = subprocess.run(["ps", "-o", "pid,args", "-g", str(proc.pid)], capture_output=True, text=True).stdout
    assert left == [], info


def test_geometry_comparison_small(tmp_path):
    """``hcbf eval geometry``: paper vs fr3_hand on Table 3's scenarios, the fast-hand margins."""
    cfg = tmp_path / "g.yaml"
    cfg.write_text(yaml.safe_dump({"table3": {"scenarios": ["easy"], "duration": 2.0},
                                   "geometry": {"fast_hand_latencies": [0.05]}}))
    out = tmp_path / "g"
    assert _eval("geometry", "--seeds", "1", "--jobs", "1", "--config", str(cfg), "--out", str(out)) == 0
    data = json.loads((out / "geometry.json").read_text())
    assert {(r["scenario"], r["geometry"]) for r in data["runs"]} == {("easy", "paper"), ("easy", "fr3_hand")}
    assert {f["margin"] for f in data["fast_hand"]} == {"reaction", "legacy", "none"}
    new = next(f for f in data["fast_hand"] if f["margin"] == "reaction")
    old = next(f for f in data["fast_hand"] if f["margin"] == "legacy")
    assert new["margin_max"] > 0.1 and old["margin_max"] == 0.0  # 50 ms frames: the old rule adds nothing
    md = (out / "geometry.md").read_text()
    assert "`fr3_hand`" in md and "`paper`" in md and "real robot's surface" in md
