"""``python -m hcbf.precompile`` (run by scripts/setup-venv.sh) builds the services' filter and
controller without a session and leaves the kernels cached: a second process finds them."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.timeout(300)
def test_precompile_runs_without_a_session_and_reports():
    out = subprocess.run([sys.executable, "-m", "hcbf.precompile"], capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    assert "kernels compiled and cached" in out.stderr
