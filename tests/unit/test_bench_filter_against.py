"""``hcbf bench filter --against``: another checkout's safety step timed in this process.

The other version is imported from its own path beside this one, and this checkout's modules
are back in place afterwards; states whose answers differ are counted.
"""

from __future__ import annotations

import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import hcbf.bench.filter  # noqa: F401 - the modules whose identity the tests check
import services.safety.filter  # noqa: F401
import shared.robot.model  # noqa: F401
from hcbf.bench import filter_against
from hcbf.bench.filter_against import AgainstError, compare

ROOT = Path(__file__).resolve().parents[2]


def _modules() -> dict:
    return {name: sys.modules[name] for name in ("hcbf.bench.filter", "services.safety.filter", "shared.robot.model")}


def test_against_this_checkout_gives_the_same_answers_and_puts_the_modules_back():
    before = _modules()
    out = compare(ROOT, samples=30, seed=2, cases=["paper", "paper_active"], rounds=2)
    assert _modules() == before  # the very same module objects: this checkout's, untouched
    assert out["rounds"] == 2 and out["against"] == str(ROOT)
    assert [c["name"] for c in out["cases"]] == ["paper", "paper_active"]
    for case in out["cases"]:
        assert case["samples"] == 30 and case["differing_states"] == 0  # the same code: the same answers
        for key in ("this", "other"):
            v = case[key]
            assert v["max_us"] >= v["p99_us"] >= v["median_us"] > 0
            assert sum(1 for _ in v["stage_us"]) >= 1
        assert set(case["this"]["stage_us"]) == set(case["other"]["stage_us"])
        assert all(math.isfinite(r) and r > 0 for r in (case["ratio"]["median"], case["ratio"]["p99"]))
    assert "fast" not in out["cases"][1]["this"]["stage_us"]  # paper_active: every state needs the QP


def _fake_checkout(root: Path, offset: float) -> Path:
    """A checkout whose 'filter' answers the bench's states with ``qdot_perf + offset``."""
    (root / "hcbf" / "bench").mkdir(parents=True)
    (root / "hcbf" / "__init__.py").write_text("")
    (root / "hcbf" / "bench" / "__init__.py").write_text("")
    (root / "hcbf" / "bench" / "filter.py").write_text(textwrap.dedent(f"""
        from types import SimpleNamespace
        import numpy as np

        class Step:
            filter = SimpleNamespace(warm_up=lambda: None)

            def __call__(self, q, qdot_perf, obstacles):
                return SimpleNamespace(stage="primary", status="ok", qdot=qdot_perf + {offset})

        def select(cases):  # this old checkout has no fr3_hand_table case
            return [SimpleNamespace(label=c) for c in cases if c != "fr3_hand_table"]

        def build(case, samples, seed):
            rng = np.random.default_rng(seed)
            return Step(), [(np.zeros(7), rng.normal(size=7), None) for _ in range(samples)]
    """))
    return root


def test_differing_answers_are_counted(tmp_path, monkeypatch):
    # This checkout's step replaced by one answering qdot_perf exactly: the fake other checkout,
    # answering qdot_perf + offset, differs in every state unless the offset is below 1e-9.
    import hcbf.bench.filter as ours

    def _fake_step(samples, seed):
        rng = np.random.default_rng(seed)

        class Step:
            filter = type("F", (), {"warm_up": staticmethod(lambda: None)})

            def __call__(self, q, qdot_perf, obstacles):
                return type("R", (), {"stage": "primary", "status": "ok", "qdot": qdot_perf})

        return Step(), [(np.zeros(7), rng.normal(size=7), None) for _ in range(samples)]

    monkeypatch.setattr(ours, "build", lambda case, samples, seed: _fake_step(samples, seed))
    far = compare(_fake_checkout(tmp_path / "far", 1e-3), samples=12, seed=0, cases=["paper"], rounds=1)
    near = compare(_fake_checkout(tmp_path / "near", 1e-12), samples=12, seed=0, cases=["paper"], rounds=1)
    assert far["cases"][0]["differing_states"] == 12
    assert near["cases"][0]["differing_states"] == 0
    assert far["cases"][0]["ratio"]["fallback_total"] is None  # every state in "primary"
    # A case the other checkout does not have (added since) is left out and listed.
    both = compare(_fake_checkout(tmp_path / "old", 0.0), samples=4, seed=0, cases=["paper", "fr3_hand_table"],
                   rounds=1)
    assert [c["name"] for c in both["cases"]] == ["paper"] and both["not_in_other"] == ["fr3_hand_table"]
    assert sys.modules["hcbf.bench.filter"] is ours


def test_a_path_that_is_not_a_checkout_is_refused(tmp_path, capsys):
    from hcbf.cli import main

    with pytest.raises(AgainstError, match="not a checkout"):
        filter_against.load_other(tmp_path, ["paper"], 4, 0)
    broken = tmp_path / "broken"
    (broken / "hcbf" / "bench").mkdir(parents=True)
    (broken / "hcbf" / "__init__.py").write_text("")
    (broken / "hcbf" / "bench" / "__init__.py").write_text("")
    (broken / "hcbf" / "bench" / "filter.py").write_text("raise ImportError('half a checkout')\n")
    with pytest.raises(AgainstError, match="does not import: half a checkout"):
        filter_against.load_other(broken, ["paper"], 4, 0)
    assert sys.modules["hcbf.bench.filter"].__file__.startswith(str(ROOT))
    assert main(["bench", "filter", "--against", str(tmp_path), "--case", "paper", "--samples", "4"]) == 2
    assert "not a checkout" in capsys.readouterr().err
    assert main(["bench", "filter", "--against", str(ROOT), "--rounds", "0"]) == 2
