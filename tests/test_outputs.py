"""Output folders (issue 15): atomic files, the manifest-checked set, no write outside the folder,
review of a broken recording, and Ctrl-C while ``plan`` starts its worker processes."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from conftest import ISAC_MISSION, MISSIONS, one_error_line, run_isac_mission
from conftest_sitl import sitl  # noqa: F401
from isac_mission import outputs
from isac_mission.cli import write_plan_outputs
from isac_mission.errors import ScenarioError
from isac_mission.flight.mission import read_mission, write_mission_files, write_waypoints
from isac_mission.solution import Solution

QUICK = MISSIONS / "quick.toml"



def snapshot(d: Path) -> dict[str, bytes]:
    """Every entry of ``d`` (hidden ones too) with its bytes."""
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


@pytest.fixture(scope="module")
def quick_solution(quick_plan_dir) -> Solution:
    return Solution.load(quick_plan_dir)


@pytest.fixture(scope="module")
def written_set(tmp_path_factory, quick_solution) -> Path:
    """The quick plan's set as write_plan_outputs writes it (once per module; copy it)."""
    d = tmp_path_factory.mktemp("written") / "out"
    write_plan_outputs(quick_solution, quick_solution.scenario, d, scenario_text=None)
    return d


@pytest.fixture
def old_set(tmp_path, written_set) -> Path:
    d = tmp_path / "out"
    shutil.copytree(written_set, d)
    return d


@pytest.fixture
def plan_set(tmp_path, quick_plan_dir) -> Path:
    """A copy of the session's ``plan`` folder (a complete set with its manifest)."""
    d = tmp_path / "plan"
    shutil.copytree(quick_plan_dir, d)
    return d


def _no_vehicle() -> list[str]:
    # nothing listens there: a run that gets past the file checks ends on the heartbeat (exit 3)
    return ["--connect", "udpout:127.0.0.1:9", "--heartbeat-timeout", "1", "--retries", "0"]


# --------------------------------------------------------------------------------- the set
def test_plan_writes_a_manifest_naming_every_other_file_with_its_sha256(quick_plan_dir):
    doc = json.loads((quick_plan_dir / outputs.MANIFEST).read_text())
    files = doc["files"]
    on_disk = {p.name for p in quick_plan_dir.iterdir()} - {outputs.MANIFEST}
    assert set(files) == on_disk
    assert {"solution.npz", "summary.json", "mission.plan", "mission.waypoints", "plan.rrd"} <= on_disk
    for name, entry in files.items():
        p = quick_plan_dir / name
        assert entry["bytes"] == p.stat().st_size
        assert entry["sha256"] == outputs.sha256(p)
    assert outputs.verify_set(quick_plan_dir) is True


def test_files_get_the_umask_mode_not_mkstemps_0600(quick_plan_dir):
    umask = os.umask(0o022)
    os.umask(umask)
    for p in quick_plan_dir.iterdir():
        assert p.stat().st_mode & 0o777 == 0o666 & ~umask, p


def test_a_new_set_replaces_the_old_and_drops_the_old_sets_extra_files(old_set, quick_solution):
    d = old_set
    (d / "flight.rrd").write_bytes(b"not part of the set")
    old = json.loads((d / outputs.MANIFEST).read_text())
    old["files"]["beampattern_slot_99.png"] = {"sha256": "0" * 64, "bytes": 1}
    (d / "beampattern_slot_99.png").write_bytes(b"x")
    (d / outputs.MANIFEST).write_text(json.dumps(old))
    write_plan_outputs(quick_solution, quick_solution.scenario, d, scenario_text=None)
    assert not (d / "beampattern_slot_99.png").exists()
    assert (d / "flight.rrd").read_bytes() == b"not part of the set"   # never named: kept
    assert outputs.verify_set(d)
    assert not [p for p in d.iterdir() if p.name.startswith(".")]       # no staging, no temp


def test_figures_drawn_in_a_worker_process_give_the_same_set(tmp_path, written_set,
                                                              quick_solution):
    """workers=2: the figures are drawn in a pool process while this one writes plan.rrd; the
    set is the serial one (plan.rrd differs only by its recording id, so its manifest entry)."""
    d = tmp_path / "out"
    write_plan_outputs(quick_solution, quick_solution.scenario, d, scenario_text=None, workers=2)
    assert outputs.verify_set(d)
    a, b = snapshot(written_set), snapshot(d)
    assert set(a) == set(b)
    assert {n for n in a if n.endswith(".png")} >= {"trajectory.png", "convergence.png"}
    for name in set(a) - {"plan.rrd", outputs.MANIFEST}:
        assert a[name] == b[name], name


def test_a_failing_recording_waits_for_the_worker_and_keeps_the_previous_set(
        old_set, quick_solution, monkeypatch):
    """plan.rrd fails (disk full) while a worker draws the figures: the worker is waited for,
    the folder is byte for byte the previous set and nothing is left in it (no staging)."""
    from isac_mission.flight import recording

    d = old_set
    before = snapshot(d)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(recording, "record_plan", full)
    with pytest.raises(ScenarioError, match="No space left on device"):
        write_plan_outputs(quick_solution, quick_solution.scenario, d, scenario_text=None,
                           workers=2)
    time.sleep(0.5)                     # a worker still writing would show up now
    assert snapshot(d) == before


@pytest.mark.parametrize("fail_at", ["first file", "a middle file", "last file", "first sync",
                                     "last sync", "manifest"])
def test_a_full_disk_during_plan_keeps_the_previous_set(old_set, quick_solution, monkeypatch,
                                                        fail_at):
    """ENOSPC while a file is being written into the staging folder, while the staged set is
    synced before the renames, or while the manifest is written: the error is raised and the
    folder is byte for byte the previous complete set."""
    d = old_set
    before = snapshot(d)
    n = len(before) - 1                 # files of the set besides the manifest
    # each file is synced once when written, once more before the renames
    at = {"first file": 0, "a middle file": n // 2, "last file": n - 1, "first sync": n,
          "last sync": 2 * n - 1, "manifest": None}[fail_at]
    real = outputs._fsync_file
    calls = []

    def full() -> OSError:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def fsync_or_full(p):
        calls.append(p)
        if len(calls) - 1 == at:
            raise full()
        real(p)

    def os_fsync_full(fd):              # the manifest is synced through its open descriptor
        raise full()

    monkeypatch.setattr(outputs, "_fsync_file", fsync_or_full)
    if at is None:
        monkeypatch.setattr(outputs.os, "fsync", os_fsync_full)
    with pytest.raises(ScenarioError, match="No space left on device") as exc:
        write_plan_outputs(quick_solution, quick_solution.scenario, d, scenario_text="changed")
    monkeypatch.undo()
    assert str(exc.value) == (f"{d}: cannot write the outputs (No space left on device); the "
                              f"folder's previous files are unchanged")
    assert at is None or len(calls) == at + 1
    assert snapshot(d) == before
    assert outputs.verify_set(d)


def test_numpy_running_out_of_space_mid_write_keeps_the_previous_set(old_set, quick_solution,
                                                                      monkeypatch):
    d = old_set
    before = snapshot(d)

    def savez_full(file, **arrays):
        with open(file, "wb") as fh:
            fh.write(b"PK\x03\x04 half a zip")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(np, "savez", savez_full)
    with pytest.raises(ScenarioError, match="No space left on device"):
        write_plan_outputs(quick_solution, quick_solution.scenario, d, scenario_text="new")
    assert snapshot(d) == before


def test_interrupt_while_the_set_is_staged_leaves_the_previous_set(old_set, quick_solution,
                                                                   monkeypatch):
    d = old_set
    before = snapshot(d)
    from isac_mission.flight import recording

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(recording, "record_plan", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_plan_outputs(quick_solution, quick_solution.scenario, d, scenario_text="new")
    assert snapshot(d) == before


def test_a_stale_mission_plan_beside_a_new_solution_is_refused_by_upload_and_review(plan_set,
                                                                                    quick_solution):
    import dataclasses
    other = dataclasses.replace(quick_solution, q=quick_solution.q + 7.0)
    stale = plan_set / "stale"
    write_mission_files(other, stale)
    shutil.copy(stale / "mission.plan", plan_set / "mission.plan")
    shutil.rmtree(stale)
    r = run_isac_mission("upload", plan_set / "mission.plan", *_no_vehicle(), timeout=120)
    assert r.returncode == 2, r.stderr
    line = one_error_line(r)
    assert f"{plan_set / 'mission.plan'}: does not match" in line and "re-run `isac-mission plan`" in line
    r = run_isac_mission("review", "--text", plan_set / "plan.rrd", timeout=120)
    assert r.returncode == 2, r.stderr
    assert f"{plan_set / 'mission.plan'}: does not match" in one_error_line(r)


def test_a_file_named_by_the_manifest_but_missing_is_refused(plan_set):
    (plan_set / "solution.npz").unlink()
    r = run_isac_mission("upload", plan_set / "mission.waypoints", *_no_vehicle(), timeout=120)
    assert r.returncode == 2, r.stderr
    assert "solution.npz: named by" in one_error_line(r)


def test_an_unreadable_manifest_is_refused(plan_set):
    (plan_set / outputs.MANIFEST).write_text("{ not json")
    r = run_isac_mission("upload", plan_set / "mission.plan", *_no_vehicle(), timeout=120)
    assert r.returncode == 2, r.stderr
    assert "not a readable output manifest" in one_error_line(r)


def test_a_lone_mission_file_without_manifest_uploads(sitl, quick_plan_dir, tmp_path):
    """A .plan from QGroundControl has no manifest beside it: not a set, uploaded as it is."""
    lone = tmp_path / "qgc" / "survey.plan"
    lone.parent.mkdir()
    shutil.copy(quick_plan_dir / "mission.plan", lone)
    mock = sitl()
    r = run_isac_mission("upload", lone, "--connect", f"udpout:127.0.0.1:{mock.port}",
                         "--heartbeat-timeout", "15", timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"uploaded and verified {len(read_mission(lone).items)} items" in r.stderr


# --------------------------------------------------------------------------------- recordings
def _cut(data: bytes, keep: str) -> bytes:
    return {"half": data[: len(data) // 2], "all but 7 bytes": data[:-7], "3 bytes": data[:3],
            "empty": b"", "junk": b"not a recording at all\n" * 100}[keep]


@pytest.mark.parametrize("keep", ["half", "all but 7 bytes", "3 bytes", "empty", "junk"])
def test_a_truncated_or_corrupt_rrd_is_refused_in_one_line(quick_plan_dir, tmp_path, keep):
    from isac_mission.flight.recording import check_rrd
    bad = tmp_path / "plan.rrd"
    bad.write_bytes(_cut((quick_plan_dir / "plan.rrd").read_bytes(), keep))
    with pytest.raises(ScenarioError) as exc:
        check_rrd(bad)
    msg = str(exc.value)
    assert msg.startswith(f"{bad}: ") and "recording" in msg and "\n" not in msg, msg


def test_review_of_a_truncated_plan_rrd_exits_2_with_one_line(plan_set, tmp_path):
    cut = _cut((plan_set / "plan.rrd").read_bytes(), "half")
    lone = tmp_path / "lone" / "plan.rrd"               # no manifest: the file itself is read
    lone.parent.mkdir()
    lone.write_bytes(cut)
    r = run_isac_mission("review", "--text", lone, timeout=120)
    assert r.returncode == 2, r.stderr
    line = one_error_line(r)
    assert line.startswith(f"error: {lone}: not a complete rerun recording ("), line
    assert "RerunWarning" not in r.stderr
    (plan_set / "plan.rrd").write_bytes(cut)            # in a set: the manifest says so first
    r = run_isac_mission("review", "--text", plan_set / "plan.rrd", timeout=120)
    assert r.returncode == 2, r.stderr
    assert f"{plan_set / 'plan.rrd'}: does not match" in one_error_line(r)


def test_review_of_a_complete_plan_rrd_still_works(quick_plan_dir):
    r = run_isac_mission("review", "--text", quick_plan_dir / "plan.rrd", timeout=120)
    assert r.returncode == 0, r.stderr
    assert "plan.rrd: plan recording" in r.stdout


# --------------------------------------------------------------------------------- where
@pytest.mark.parametrize("name, folder", [("../../x", "_.._x"), ("/etc/cron.d/x", "_etc_cron.d_x"),
                                          ("..", "scenario"), ("a b/c", "a_b_c"),
                                          (".hidden", "hidden"), ("quick", "quick")])
def test_scenario_name_is_one_path_component(name, folder):
    assert outputs.safe_component(name) == folder
    assert Path(folder).name == folder and folder not in (".", "..")


def test_plan_without_out_never_writes_outside_out(tmp_path):
    """name = "../../x": the default folder is out/_.._x under the working folder. (An
    infeasible start makes the plan stop right after the folder is made.)"""
    toml = QUICK.read_text().replace('name = "quick"', 'name = "../../x"')
    toml = toml.replace("gamma_db = -43.0", "gamma_db = 30.0")
    assert '"../../x"' in toml and "gamma_db = 30.0" in toml
    cwd = tmp_path / "a" / "b"
    cwd.mkdir(parents=True)
    sc = tmp_path / "s.toml"
    sc.write_text(toml)
    r = run_isac_mission("plan", sc, cwd=cwd, timeout=120)
    assert r.returncode == 2, r.stderr
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == [
        "a", "a/b", "a/b/out", "a/b/out/_.._x", "s.toml"]


def test_out_naming_an_existing_file_fails_before_planning(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("keep me")
    r = run_isac_mission("plan", QUICK, "--out", f, timeout=120)
    assert r.returncode == 2, r.stderr
    assert one_error_line(r) == f"error: --out {f}: exists and is not a folder"
    assert f.read_text() == "keep me"


def test_a_symlinked_mission_file_is_replaced_not_followed(tmp_path, quick_solution):
    """Choice: the link itself is replaced by the new file; its target is never written."""
    target = tmp_path / "elsewhere" / "precious.waypoints"
    target.parent.mkdir()
    target.write_text("QGC WPL 110\nprecious\n")
    d = tmp_path / "out"
    d.mkdir()
    (d / "mission.waypoints").symlink_to(target)
    (d / "summary.json").symlink_to(target)
    write_plan_outputs(quick_solution, quick_solution.scenario, d, scenario_text=None)
    assert target.read_text() == "QGC WPL 110\nprecious\n"
    for name in ("mission.waypoints", "summary.json"):
        assert not (d / name).is_symlink() and (d / name).is_file()
    assert outputs.verify_set(d)
    # the single-file writer too
    link = tmp_path / "lone.waypoints"
    link.symlink_to(target)
    write_waypoints(read_mission(d / "mission.waypoints"), link)
    assert target.read_text() == "QGC WPL 110\nprecious\n" and not link.is_symlink()


# --------------------------------------------------------------------------------- Ctrl-C
@pytest.mark.parametrize("delay_s", [0.0, pytest.param(0.002, marks=pytest.mark.slow), 0.01,
                                     pytest.param(0.05, marks=pytest.mark.slow)])
def test_ctrl_c_right_at_worker_start_exits_130_without_outputs(tmp_path, delay_s):
    """SIGINT delay_s after the first worker process exists, i.e. while the pool forks (the
    window where it was swallowed by the after-fork hooks): exit 130, no output set."""
    out = tmp_path / "plan"
    log = tmp_path / "err.txt"
    env = dict(os.environ, ISAC_NO_PROGRESS="1")
    with open(log, "w") as fh:
        proc = subprocess.Popen([str(ISAC_MISSION), "plan", str(QUICK), "--out", str(out),
                                 "--workers", "2"], stdout=subprocess.DEVNULL, stderr=fh,
                                stdin=subprocess.DEVNULL, env=env)
    try:
        parent = psutil.Process(proc.pid)
        deadline = time.monotonic() + 120
        while proc.poll() is None and not parent.children():
            assert time.monotonic() < deadline, "no worker process started"
            time.sleep(0.0005)
        assert proc.poll() is None, log.read_text()
        if delay_s:
            time.sleep(delay_s)
        proc.send_signal(signal.SIGINT)
        rc = proc.wait(120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    err = log.read_text()
    assert rc == 130, err
    assert [ln for ln in err.splitlines() if ln.strip()] == ["interrupted"], err
    assert not out.exists() or not any(out.iterdir()), sorted(out.iterdir())

