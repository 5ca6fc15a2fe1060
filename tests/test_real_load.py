"""Issue 20, item 9, the CI-sized run: hover9-vcf through real cflib on the test session's busy machine (the
other xdist worker is the load; the script adds busy processes), with the ground station paused at take-off
and while flocking, judged on the virtual fleet's truth (`python scripts/real_load.py` flies ten runs beside
two busy processes, with a third pause while landing)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_real_path_beside_busy_processes_lands_every_drone(tmp_path):
    spec = importlib.util.spec_from_file_location("real_load", ROOT / "scripts" / "real_load.py")
    real_load = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(real_load)
    r = real_load.one_run(0, real_load.SHORT_PAUSES, tmp_path)
    assert r["problems"] == [], r
    assert r["landed"] == 9 and r["fell"] == [] and r["min_pair_m"] >= 0.14
    # pauses under the overrun limit are the ground station's, not the drones' silence: nobody was taken for lost
    assert r["outcome"] == "completed", r
