"""Issue 26: what the commands say off a terminal (a pipe, a file, a script): every row whole on one line, every
header as written, no Python reprs, and the metrics window as the flight really had it."""

from __future__ import annotations

import json
from pathlib import Path

from cfflock.cli import main
from cfflock.lab.phases import hover9_timeline
from cfflock.log.render import window_words

ROOT = Path(__file__).resolve().parents[1]
HOVER9 = ROOT / "missions" / "hover9.yaml"


def test_check_prints_its_headers_as_written(capsys, monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)  # xdist's workers export COLUMNS=80: a width asked for is kept
    assert main(["check", str(HOVER9)]) == 0
    out = capsys.readouterr().out
    assert "t [s]" in out  # not eaten as rich markup
    assert max(len(x) for x in out.splitlines()) > 80  # off a terminal: not folded to 80 columns


def test_an_aborted_flight_says_its_window_was_cut_and_lists_its_events(capsys, monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)
    tl = json.dumps(hover9_timeline(30.0, None))  # metrics 6-30 s; a critical battery lands all at 9 s
    rc = main(["sim", str(HOVER9), "--no-log", "--set", f"timeline={tl}",
               "--fault", "battery_sag@9:cf05:magnitude=0.9"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "metrics window 6–30 s, cut at" in out and "(the flight ended early)" in out
    assert "{'" not in out and "None" not in out  # no Python repr of an event
    rows = [ln for ln in out.splitlines() if "battery_critical" in ln]
    assert len(rows) >= 9 and all(r.rstrip(" │").endswith("V < 3.1 V)") for r in rows), out  # each whole, one row


def test_window_words():
    assert window_words((10, 62), 70.0) == "metrics window 10–62 s"
    assert window_words([10, 62], 35.25) == "metrics window 10–62 s, cut at 35.2 s (the flight ended early)"
    assert window_words((10, 62), 8.0) == "metrics window 10–62 s not reached (the flight ended at 8.0 s)"


def test_check_lists_every_drone_and_what_a_crazyswarm_file_left_out(capsys, monkeypatch):
    monkeypatch.delenv("COLUMNS", raising=False)
    assert main(["check", str(ROOT / "missions" / "lab-crazyswarm.yaml")]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {ln.split()[0]: ln.split() for ln in lines if ln.strip().startswith("cf") and "radio://" in ln}
    assert sorted(rows) == ["cf01", "cf02", "cf03", "cf04", "cf06", "cf07", "cf08", "cf09"]
    assert rows["cf04"][1:4] == ["radio://1/90/2M/E7E7E7E704", "Crazyradio", "1"]
    assert "(-0.50, 0.00, 0.00)" in " ".join(rows["cf04"]) and "(-0.50, 0.00, 1.20)" in " ".join(rows["cf04"])
    assert "crazyflies.yaml: robot cf05 left out (enabled: false)" in lines
    assert any(ln.startswith("crazyflies.yaml: not used by cfflock: all (") and "firmware_params" in ln
               for ln in lines)


def test_replay_labels_the_whole_flight_by_its_source():
    """A real-mode (vcf) log's whole-flight figures are estimates: replay said "(truth)" for them."""
    from cfflock.log.render import _flight_line

    fl = {"flight_truth": "estimate", "flight_min_pair_m": 0.3, "flight_min_pair_drones": ["cf01", "cf02"],
          "flight_min_pair_t": 4.0, "flight_max_fence_excursion_m": 0.0}
    assert _flight_line(fl).startswith("whole flight (estimate): closest airborne pair 0.300 m")
    assert _flight_line({**fl, "flight_truth": "truth"}).startswith("whole flight (truth):")
