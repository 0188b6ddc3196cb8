"""The Figure 5 example against the real server: the paper's Table 1 maneuver, plotted."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import EXAMPLES, ServerProc

pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize("mode", [[], ["--real-time", "--speed", "10"]], ids=["batch", "real-time"])
def test_figure5_plots_the_table1_run(server: ServerProc, tmp_path: Path, mode: list[str]) -> None:
    png = tmp_path / "figure5.png"
    env = dict(os.environ)
    if server.token:
        env["PENDULAB_TOKEN"] = server.token
    r = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "figure5.py"),
            "--server",
            server.url,
            "-o",
            str(png),
            "--json",
            *mode,
        ],
        capture_output=True,
        text=True,
        timeout=50,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout.strip().splitlines()[-1])
    assert rep["state"] == "finished" and rep["samples"] == 25000
    # What the panels show is what the server summarised.
    assert rep["max_abs_u"] == pytest.approx(rep["summary"]["max_abs_u"], abs=1e-12)
    assert rep["max_theta2_dev"] == pytest.approx(rep["summary"]["max_theta2_dev"], abs=1e-12)
    # Table 1 ends at θ1 = 3π/4 and needs ~1.49 N·m (the README's figure for seed 1).
    assert rep["final_theta1"] == pytest.approx(2.356, abs=0.03)
    assert rep["max_abs_u"] == pytest.approx(1.4881, abs=1e-3)
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
