"""Bad input an outside user tries, through the console-script entry ``isac_mission.cli.main``
(in this process, as the installed ``isac-mission`` calls it; one case in a subprocess): every
case exits as README "Usage" states (2 bad input, 3 link failure) with one ``error:`` line
naming the file, field or flag, never a traceback. The cases and what each printed before the
fix are in docs/errors.md."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest

from conftest import ISAC_MISSION, MISSIONS
from scenario_cases import to_toml

from isac_mission import cli

QUICK = MISSIONS / "quick.toml"
ARRAYS = ("q", "w", "Rs", "rates", "gains", "thresholds", "users", "targets", "alpha", "origin",
          "start_m", "end_m")


def run_cli(capsys, *args) -> tuple[int, str, str]:
    """``isac-mission ARGS`` through the console script's entry point: (exit code, stdout, stderr)."""
    with pytest.raises(SystemExit) as exit_:
        cli.main([str(a) for a in args])
    cap = capsys.readouterr()
    return exit_.value.code, cap.out, cap.err


def error_line(out: str, err: str) -> str:
    """The single ``error: ...`` line (and no traceback anywhere)."""
    assert "Traceback" not in out + err, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def scenario(tmp_path: Path, name: str, edit) -> Path:
    data = tomllib.loads(QUICK.read_text())
    edit(data)
    p = tmp_path / f"{name}.toml"
    p.write_text(to_toml(data))
    return p


# ------------------------------------------------------------------ plan folders (solution files)
@pytest.fixture(scope="module")
def plan_folder(tmp_path_factory) -> Path:
    """A hover plan of quick.toml (the quickest full set: solution.npz, summary.json, mission
    files, plan.rrd, manifest.json)."""
    out = tmp_path_factory.mktemp("bad-inputs") / "hover"
    r = subprocess.run([str(ISAC_MISSION), "plan", str(QUICK), "--mode", "hover", "--out", str(out),
                        "--workers", "1"], capture_output=True, text=True, timeout=900,
                       env=dict(os.environ, ISAC_NO_PROGRESS="1"))
    assert r.returncode == 0, r.stderr
    return out


def _loose_copy(plan_folder: Path, tmp_path: Path) -> Path:
    """The set without its manifest: files a user copied or edited (nothing to check them by)."""
    d = tmp_path / "copy"
    shutil.copytree(plan_folder, d)
    (d / "manifest.json").unlink()
    return d


def _truncate(p: Path) -> None:
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _rewrite_npz(p: Path, **changes) -> None:
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    np.savez(p, **arrays)


def _commands(d: Path, port: int) -> list[tuple]:
    """Every command that reads a plan folder's solution, none of which may reach the link."""
    link = ("--connect", f"udpout:127.0.0.1:{port}", "--heartbeat-timeout", "1")
    return [("review", d / "plan.rrd", "--text"),
            ("check", QUICK, "--plan", d, "--workers", "1"),
            ("fly", d, "--offboard", *link),
            ("upload", d / "mission.plan", "--record", d / "flight.rrd", *link)]


@pytest.mark.parametrize("damage, names", [
    (lambda d: _truncate(d / "solution.npz"), "solution.npz: not a complete solution file"),
    (lambda d: (d / "solution.npz").write_bytes(b""), "solution.npz: not a complete solution file"),
    (lambda d: (d / "summary.json").write_text("{not json"), "summary.json: not JSON"),
    (lambda d: _rewrite_npz(d / "solution.npz", Rs=None), "solution.npz: Rs: missing"),
    (lambda d: _rewrite_npz(d / "solution.npz", w=np.zeros((1, 3, 5), complex)),
     "solution.npz: w: has shape (1, 3, 5), expected (N, K, M)"),
    (lambda d: _rewrite_npz(d / "solution.npz", q=np.full((1, 2), np.nan)),
     "solution.npz: q: must hold finite numbers"),
    (lambda d: (d / "summary.json").write_text(json.dumps(
        {k: v for k, v in json.loads((d / "summary.json").read_text()).items() if k != "mode"})),
     "summary.json: mode: missing"),
], ids=["truncated-npz", "empty-npz", "summary-not-json", "array-missing", "wrong-shape",
        "nan-position", "summary-key-missing"])
def test_a_damaged_solution_without_manifest_exits_2_naming_file_and_array(
        capsys, plan_folder, tmp_path, damage, names):
    # before: review, check --plan, fly --offboard and upload --record died with a traceback
    # (BadZipFile, JSONDecodeError, KeyError) and exit 1
    d = _loose_copy(plan_folder, tmp_path)
    damage(d)
    port = _free_port()      # nobody listens: the file must be refused before any link
    for args in _commands(d, port):
        code, out, err = run_cli(capsys, *args)
        line = error_line(out, err)
        assert code == 2, (args[0], err)
        assert names in line, (args[0], line)
        assert not (d / "flight.rrd").exists()


def test_a_truncated_solution_inside_a_set_is_refused_by_its_manifest(capsys, plan_folder, tmp_path):
    # before: fly --offboard and check --plan read it anyway (traceback, exit 1)
    d = tmp_path / "set"
    shutil.copytree(plan_folder, d)
    _truncate(d / "solution.npz")
    for args in _commands(d, _free_port()):
        code, out, err = run_cli(capsys, *args)
        assert code == 2, (args[0], err)
        assert "solution.npz: does not match" in error_line(out, err) and "manifest.json" in err


def test_the_console_script_reports_a_truncated_solution_in_one_line(plan_folder, tmp_path):
    d = _loose_copy(plan_folder, tmp_path)
    _truncate(d / "solution.npz")
    r = subprocess.run([str(ISAC_MISSION), "review", str(d / "plan.rrd"), "--text"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error: ") and "Traceback" not in r.stderr
    assert "solution.npz" in r.stderr


def test_a_good_folder_still_loads_to_the_same_arrays(plan_folder):
    from isac_mission.solution import Solution
    sol = Solution.load(plan_folder)
    with np.load(plan_folder / "solution.npz") as z:
        for name in ARRAYS:
            assert np.array_equal(z[name], getattr(sol, name) if hasattr(sol, name)
                                  else getattr(sol.scenario, name)), name


# ------------------------------------------------------------------ --connect
def _free_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("connect, says", [
    ("udpout:127.0.0.1:99999", "port 1..65535"),       # before: OverflowError traceback, exit 1
    ("udpin:127.0.0.1:0", "port 1..65535"),
    ("tcp:127.0.0.1:x", "port 1..65535"),
    ("", "--connect: empty"),                           # before: exit 3 "cannot open : ..."
])
def test_a_malformed_connection_string_exits_2_naming_connect(capsys, plan_folder, connect, says):
    for args in (("upload", plan_folder / "mission.plan"), ("fly", plan_folder, "--offboard"),
                 ("clear",)):
        code, out, err = run_cli(capsys, *args, "--connect", connect, "--heartbeat-timeout", "1")
        line = error_line(out, err)
        assert code == 2, (args[0], err)
        assert "--connect" in line and says in line, line


def test_a_regular_file_as_connection_exits_2_instead_of_hanging(plan_folder):
    # before: pymavlink replayed the file as a log and the heartbeat wait never returned
    # (killed after 300 s); the subprocess bound only turns such a hang into a failure
    r = subprocess.run([str(ISAC_MISSION), "upload", str(plan_folder / "mission.plan"),
                        "--connect", str(QUICK), "--heartbeat-timeout", "1"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert f"--connect {QUICK}: is a regular file" in r.stderr


def test_nobody_listening_is_still_a_link_failure(capsys, plan_folder):
    code, out, err = run_cli(capsys, "upload", plan_folder / "mission.plan", "--connect",
                             f"udpout:127.0.0.1:{_free_port()}", "--heartbeat-timeout", "0.5")
    assert code == 3 and "no heartbeat" in error_line(out, err)


# ------------------------------------------------------------------ mission files
@pytest.mark.parametrize("mission, says", [
    ("x", "mission.items: must be a list of items"),     # before: "mission.items is missing"
    ({"plannedHomePosition": [0, 0, 0]}, "mission.items: is missing"),
])
def test_a_plan_whose_items_are_not_a_list_says_so(capsys, tmp_path, plan_folder, mission, says):
    doc = json.loads((plan_folder / "mission.plan").read_text())
    doc["mission"] = {**doc["mission"], "items": mission} if mission == "x" else mission
    p = tmp_path / "bad.plan"
    p.write_text(json.dumps(doc))
    code, out, err = run_cli(capsys, "upload", p, "--connect", f"udpout:127.0.0.1:{_free_port()}",
                             "--heartbeat-timeout", "1")
    assert code == 2 and says in error_line(out, err)


# ------------------------------------------------------------------ scenarios and options
@pytest.mark.parametrize("command", [("plan",), ("check",), ("sweep", "gamma")])
def test_workers_below_one_exits_2(capsys, tmp_path, command):
    # before: --workers 0 and -3 ran the whole plan on one process
    code, out, err = run_cli(capsys, *command, QUICK, "--workers", "0", *(
        ("--out", tmp_path / "o") if command[0] != "check" else ()))
    assert code == 2 and "--workers" in error_line(out, err)
    assert not (tmp_path / "o").exists()


def test_one_slot_from_start_to_a_different_end_names_uav_slots(capsys, tmp_path):
    # before: "no duration suffices: start and end lie in different feasible regions
    # (lower radio.gamma_db)", which no change of gamma_db fixes
    p = scenario(tmp_path, "n1", lambda d: d["uav"].update(slots=1))
    code, out, err = run_cli(capsys, "plan", p, "--workers", "1", "--out", tmp_path / "o")
    line = error_line(out, err)
    assert code == 2 and "uav.slots = 1" in line and "uav.end_m" in line, line
    assert "feasible regions" not in line


def test_one_slot_with_start_equal_to_end_is_not_refused_by_reachability():
    from isac_mission.model.scenario import load_scenario
    from isac_mission.planning.feasibility import require_reachable
    sc = load_scenario(QUICK)
    require_reachable(sc.replace(slots=1, end_m=sc.start_m.copy()))


@pytest.mark.parametrize("accel", [1e300, 1e-9])
def test_check_and_hover_plan_refuse_an_acceleration_px4_cannot_be_set_to(capsys, tmp_path, accel):
    # gamma 0 dB is infeasible everywhere: before, the hover plan ran first and reported
    # radio.gamma_db, and check exited 0 with max_accel_mps2 = 1e300
    def edit(d):
        d["uav"]["max_accel_mps2"] = accel
        d["radio"]["gamma_db"] = 0.0
    p = scenario(tmp_path, "acc", edit)
    for args in (("plan", p, "--mode", "hover", "--out", tmp_path / "o"), ("check", p)):
        code, out, err = run_cli(capsys, *args, "--workers", "1")
        line = error_line(out, err)
        assert code == 2 and "uav.max_accel_mps2" in line and "MPC_ACC_HOR" in line, line


@pytest.mark.parametrize("field, value", [("radio.antennas", 0), ("uav.slots", 0), ("uav.slots", -3)])
def test_a_lower_bound_does_not_cite_a_max_limit(capsys, tmp_path, field, value):
    table, key = field.split(".")
    p = scenario(tmp_path, "low", lambda d: d[table].update({key: value}))
    code, out, err = run_cli(capsys, "check", p, "--workers", "1")
    line = error_line(out, err)
    assert code == 2 and f"{field}: must be >= 1" in line and "MAX_" not in line, line


@pytest.mark.parametrize("edit, field", [
    (lambda d: d["uav"].update(colour="red"), "uav.colour: unknown key"),
    (lambda d: d.update(extra={"a": 1}), "extra: unknown key"),
    (lambda d: d["uav"].pop("duration_s"), "uav.duration_s: required field is missing"),
    (lambda d: d["radio"].update(gamma_db=float("nan")), "radio.gamma_db"),
    (lambda d: d["uav"].update(max_speed_mps=float("inf")), "uav.max_speed_mps"),
    (lambda d: d["uav"].update(altitude_m=0.0), "uav.altitude_m: must be >= 1"),
])
def test_scenario_field_errors_name_the_field_in_every_command(capsys, tmp_path, edit, field):
    p = scenario(tmp_path, "bad", edit)
    for args in (("plan", p, "--out", tmp_path / "o"), ("check", p), ("sweep", "gamma", p, "--out",
                                                                      tmp_path / "s")):
        code, out, err = run_cli(capsys, *args, "--workers", "1")
        assert code == 2 and field in error_line(out, err), (args[0], err)
    assert not (tmp_path / "o").exists() and not (tmp_path / "s").exists()
