"""``hcbf bench perception --json OUT`` writes fps and per-stage latencies (pose extra needed)."""

from __future__ import annotations

import json
import sys

import pytest

from hcbf.cli import main as hcbf_main
from services.perception.pose import POSE_EXTRA_HINT


def _have(mod: str) -> bool:
    try:
        __import__(mod)
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not (_have("mediapipe") and _have("skimage")),
                    reason=f"the pose model extra is not installed: {POSE_EXTRA_HINT}")
def test_bench_perception_writes_the_documented_json(tmp_path):
    out = tmp_path / "bench.json"
    assert hcbf_main(["bench", "perception", "--frames", "15", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert isinstance(doc["fps"], float) and doc["fps"] > 0
    for stage in ("pose", "deproject", "tracking", "total"):
        s = doc["stages_ms"][stage]
        assert set(s) >= {"median", "p99"} and 0 <= s["median"] <= s["p99"]
    assert doc["input"]["width"] == 640 and doc["input"]["height"] == 480
    assert doc["person_found_fraction"] > 0.9


def test_bench_perception_without_the_extra_says_what_to_install(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mediapipe", None)
    assert hcbf_main(["bench", "perception", "--frames", "2"]) == 2
    err = capsys.readouterr().err
    assert "hcbf[pose]" in err or ".[pose]" in err  # the helper's line (skimage) or the pose model's hint
    assert err.count("\n") == 1
