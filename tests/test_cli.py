"""The `isac-mission` command line: outputs, exit codes, one-line errors (no tracebacks)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission.solution import Solution

from conftest import one_error_line, run_isac_mission

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "missions" / "quick.toml"
SUMMARY_KEYS = {"design", "mode", "avg_weighted_sum_rate", "iterations", "history", "solve_s",
                "feasible", "scenario"}
NPZ_KEYS = {"q", "w", "Rs", "rates", "gains", "thresholds", "users", "targets", "alpha",
            "altitude_m", "antennas", "spacing_wavelengths", "max_power_w", "ref_gain", "noise_w",
            "gamma", "slot_s", "max_speed_mps"}


def run_cli(*args, timeout=600, cwd=ROOT):
    """The installed ``isac-mission`` console script, as a user runs it."""
    return run_isac_mission(*args, timeout=timeout, cwd=cwd)



def _edited_quick(tmp_path, old, new):
    text = QUICK.read_text()
    assert old in text
    p = tmp_path / "edited.toml"
    p.write_text(text.replace(old, new))
    return p


@pytest.fixture(scope="module")
def hover_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("hover")
    r = run_cli("plan", QUICK, "--mode", "hover", "--out", out, "--workers", "2")
    assert r.returncode == 0, r.stderr
    return out


def test_plan_hover_writes_every_output(hover_dir):
    for name in ("solution.npz", "summary.json", "mission.plan", "mission.waypoints", "plan.rrd",
                 "hover_map.png"):
        assert (hover_dir / name).stat().st_size > 0, name
    summary = json.loads((hover_dir / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["mode"] == "hover" and summary["design"] == "isac" and summary["feasible"]
    with np.load(hover_dir / "solution.npz") as z:
        assert NPZ_KEYS <= set(z.files)
        assert z["q"].shape == (1, 2) and z["w"].shape == (1, 3, 6) and z["Rs"].shape == (1, 6, 6)
    sol = Solution.load(hover_dir)
    assert_allclose(summary["avg_weighted_sum_rate"], sol.avg_weighted_sum_rate)
    assert sol.violations() == []


def test_plan_summary_is_sorted_json(hover_dir):
    text = (hover_dir / "summary.json").read_text()
    assert text == json.dumps(json.loads(text), indent=2, sort_keys=True) + "\n"


def test_review_text_summary_of_a_plan(hover_dir):
    r = run_cli("review", hover_dir / "plan.rrd", "--text")
    assert r.returncode == 0, r.stderr
    assert "slot" in r.stdout.lower() and "sum rate" in r.stdout.lower()


def test_check_prints_the_feasibility_report():
    r = run_cli("check", QUICK, "--workers", "2")
    assert r.returncode == 0, r.stderr
    for phrase in ("feasible fraction", "best location", "Gamma_max", "start:", "end:",
                   "reachability"):
        assert phrase in r.stdout, r.stdout


def test_invalid_scenario_exits_2_naming_the_field(tmp_path):
    bad = _edited_quick(tmp_path, "antennas = 6", "antennas = 0")
    r = run_cli("plan", bad, "--mode", "hover", "--out", tmp_path / "o")
    assert r.returncode == 2
    assert "radio.antennas: must be >= 1" in one_error_line(r)
    assert not (tmp_path / "o").exists()


def test_infeasible_gamma_exits_2_with_the_largest_feasible_gamma(tmp_path):
    bad = _edited_quick(tmp_path, "gamma_db = -43.0", "gamma_db = -30.0")
    r = run_cli("plan", bad, "--mode", "hover", "--out", tmp_path / "o", "--workers", "2")
    assert r.returncode == 2
    line = one_error_line(r)
    assert "largest feasible Gamma is -35.91 dB" in line and "(500.0, 600.0)" in line, line


def test_missing_file_exits_2(tmp_path):
    r = run_cli("check", tmp_path / "nope.toml")
    assert r.returncode == 2 and "cannot read" in one_error_line(r)


def test_hover_only_designs_are_enforced(tmp_path):
    r = run_cli("plan", QUICK, "--mode", "hover", "--design", "straight", "--out", tmp_path)
    assert r.returncode == 2 and "mobile benchmark" in one_error_line(r)


def _free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_upload_to_nobody_exits_3_in_bounded_time(hover_dir):
    port = _free_udp_port()
    r = run_cli("upload", hover_dir / "mission.plan", "--connect", f"udpout:127.0.0.1:{port}",
                "--heartbeat-timeout", "2", timeout=60)
    assert r.returncode == 3, r.stderr
    assert one_error_line(r) == f"error: link: no heartbeat from udpout:127.0.0.1:{port} after 2 s"


def test_upload_record_needs_the_solution(tmp_path, hover_dir):
    plan = tmp_path / "mission.plan"
    plan.write_text((hover_dir / "mission.plan").read_text())
    r = run_cli("upload", plan, "--record", tmp_path / "f.rrd", "--heartbeat-timeout", "1")
    assert r.returncode == 2 and "solution.npz" in one_error_line(r)


def test_upload_and_fly_hover_plan_on_sitl_mock(hover_dir, tmp_path):
    port = _free_udp_port()
    mock = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--connect",
                             f"udpin:127.0.0.1:{port}", "--speedup", "20", "-q"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rec = hover_dir / "flight.rrd"
        r = run_cli("upload", hover_dir / "mission.plan", "--connect", f"udpout:127.0.0.1:{port}",
                    "--start", "--record", rec, timeout=300)
        assert r.returncode == 0, r.stderr
        assert "verified" in r.stderr and "flight completed" in r.stderr
        from isac_mission.flight.recording import summarize
        s = summarize(rec)
        assert s["samples"] > 10
    finally:
        mock.terminate()
        mock.wait(timeout=10)
