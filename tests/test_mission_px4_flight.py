"""Flying dynamics-aware plans on the PX4-like mock (issue 14), all real: ``isac-mission plan``,
``sitl-mock`` as a subprocess on 127.0.0.1 UDP, ``isac-mission upload --start --record`` and
``review``. Parameters the mission needs (mission.params) are set and read back by upload; a
refused one is exit 3 naming it."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from numpy.testing import assert_allclose  # noqa: E402

from conftest import MISSIONS, run_isac_mission  # noqa: E402
from conftest_sitl import Gcs, sample_mission, sitl, start_mock, write_plan  # noqa: E402,F401

QUICK_PX4 = MISSIONS / "quick_px4.toml"


def read_param(gcs: Gcs, name: str, timeout: float = 3.0) -> float:
    gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
    msg = gcs.recv("PARAM_VALUE", timeout, cond=lambda m: m.param_id == name)
    assert msg is not None, f"no PARAM_VALUE for {name}"
    return float(msg.param_value)


def write_params(path, params: dict) -> None:
    path.write_text("# test\n" + "".join(f"1\t1\t{k}\t{v}\t9\n" for k, v in params.items()))


def test_upload_sets_and_reads_back_the_missions_parameters(sitl, tmp_path):
    mock = sitl("--home=22.5960,113.9930,0")
    plan = write_plan(tmp_path / "m.plan", sample_mission())
    write_params(tmp_path / "m.params", {"MPC_XY_VEL_MAX": 15.5, "MPC_ACC_HOR": 4.0})
    r = run_isac_mission("upload", plan, "--connect", f"udpout:127.0.0.1:{mock.port}", timeout=120)
    assert r.returncode == 0, r.stderr
    assert "set and verified the parameters" in r.stderr
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert_allclose([read_param(gcs, "MPC_XY_VEL_MAX"), read_param(gcs, "MPC_ACC_HOR")],
                        [15.5, 4.0], rtol=1e-7)


def test_a_refused_parameter_is_exit_3_naming_it_and_nothing_is_uploaded(sitl, tmp_path):
    mock = sitl("--home=22.5960,113.9930,0")
    plan = write_plan(tmp_path / "m.plan", sample_mission())
    # outside PX4's MPC_ACC_HOR range [2, 15]: the vehicle keeps 3
    write_params(tmp_path / "m.params", {"MPC_XY_VEL_MAX": 15.5, "MPC_ACC_HOR": 50.0})
    r = run_isac_mission("upload", plan, "--connect", f"udpout:127.0.0.1:{mock.port}", timeout=120)
    assert r.returncode == 3, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "MPC_ACC_HOR" in errors[0] and "refused 50" in errors[0], r.stderr
    assert "Traceback" not in r.stderr
    with Gcs(mock.port) as gcs:
        gcs.connect()
        assert read_param(gcs, "MPC_ACC_HOR") == 3.0
        gcs.mav.mission_request_list_send(1, 1, 0)
        count = gcs.recv("MISSION_COUNT", 3.0)
        assert count is not None and count.count == 0        # the mission was not sent


def test_a_bad_params_file_is_exit_2_naming_the_line(tmp_path):
    plan = write_plan(tmp_path / "m.plan", sample_mission())
    (tmp_path / "m.params").write_text("1\t1\tMPC_ACC_HOR\tnan\t9\n")
    r = run_isac_mission("upload", plan, "--connect", "udpout:127.0.0.1:9", timeout=60)
    assert r.returncode == 2, r.stderr
    assert "line 1" in r.stderr and "MPC_ACC_HOR" in r.stderr


@pytest.fixture(scope="module")
def px4_flight(tmp_path_factory):
    """quick_px4.toml planned (dynamics-aware) and flown on sitl-mock with PX4 defaults."""
    d = tmp_path_factory.mktemp("px4flight")
    r = run_isac_mission("plan", QUICK_PX4, "--out", d, "--workers", "1", timeout=900)
    assert r.returncode == 0, r.stderr
    plan = json.loads((d / "mission.plan").read_text())
    lat, lon, alt = plan["mission"]["plannedHomePosition"]
    mock = start_mock(d, f"--home={lat},{lon},{alt}", "--speedup", "20").wait_ready()
    try:
        up = run_isac_mission("upload", d / "mission.plan", "--connect",
                              f"udpout:127.0.0.1:{mock.port}", "--start", "--record",
                              d / "flight.rrd", timeout=600)
    finally:
        mock.stop()
    assert up.returncode == 0, up.stderr + mock.log()[-2000:]
    return d, r, up


def test_plan_writes_the_parameters_and_predicts_the_px4_flight(px4_flight):
    d, r, up = px4_flight
    text = (d / "mission.params").read_text()
    rows = {ln.split("\t")[2]: float(ln.split("\t")[3]) for ln in text.splitlines()
            if ln and not ln.startswith("#")}
    # PX4 limits each axis to MPC_ACC_HOR: A / sqrt(2) keeps the norm within max_accel_mps2 = 3
    assert_allclose(rows["MPC_ACC_HOR"], 3.0 / np.sqrt(2.0), rtol=1e-8)
    assert 12.0 < rows["MPC_XY_VEL_MAX"] <= 20.0
    assert "the plan is its predicted flight" in r.stderr and "of the optimiser's 8-slot average" in r.stderr
    assert "set and verified the parameters" in up.stderr


def test_the_saved_plan_is_its_predicted_px4_flight(px4_flight):
    """solution.npz is the schedule re-timed to the compiled mission's predicted flight: its
    points are the model's positions at their instants, it meets PX4's limits, and compiling
    it again gives the same items."""
    from isac_mission.flight import compiler
    from isac_mission.solution import Solution
    d, _, _ = px4_flight
    sol = Solution.load(d)
    assert sol.diagnostics["flown_as"] == compiler.FLOWN_AS
    assert sol.violations() == []
    c = compiler.compile_mission(sol)
    assert_allclose(c.prediction.flight.at(np.arange(sol.N) * sol.slot_s), sol.q, atol=1e-6)
    assert c.prediction.ratio >= 0.99 and c.prediction.worst_margin_db >= -0.5
    plan = json.loads((d / "mission.plan").read_text())["mission"]["items"]
    again = compiler._items(sol, c.waypoints, "land")
    assert [it["command"] for it in plan] == [it.command for it in again.items]
    assert_allclose([it["params"][:2] for it in plan], [[it.param1, it.param2] for it in again.items])


def test_saved_px4_plan_meets_the_acceleration_norm_and_rests_at_start_and_end(px4_flight):
    """Issue 13: the trajectory the tool emits (solution.npz's q, the predicted PX4 flight)
    respects ||v[n+1] - v[n]|| <= max_accel_mps2 slot_s with v[n] = (q[n+1] - q[n]) / slot_s,
    and starts and ends at rest (virtual v = 0 before q[0] and after q[N-1]) at s and e,
    recomputed by hand from the file. Tolerances: 0.1 % on the acceleration (positions
    interpolated between the model's 20 ms steps), 5 cm on the end point (PX4 approaches its last
    waypoint exponentially)."""
    d, _, _ = px4_flight
    with np.load(d / "solution.npz") as z:
        q, dt = z["q"], float(z["slot_s"])
        A, V = float(z["max_accel_mps2"]), float(z["max_speed_mps"])
        s, e = z["start_m"], z["end_m"]
    assert A == 3.0 and q.shape[0] > 100
    v = np.vstack([[0.0, 0.0], np.diff(q, axis=0) / dt, [0.0, 0.0]])     # rests at both ends
    acc = np.linalg.norm(np.diff(v, axis=0), axis=1) / dt
    assert acc.max() <= A * (1 + 1e-3), (acc.argmax(), acc.max())
    assert np.linalg.norm(v[1:-1], axis=1).max() <= V * (1 + 1e-6)
    assert_allclose(q[0], s, atol=1e-9)
    assert np.linalg.norm(q[-1] - e) <= 0.05
    assert np.linalg.norm(v[1]) <= A * dt and np.linalg.norm(v[-2]) <= A * dt   # at rest


def test_the_flown_plan_keeps_the_schedules_beam_sets(px4_flight):
    """The beams along the predicted flight are re-optimised per beam set, as the optimiser's
    schedule holds them: every group of rate_points consecutive points (point i in group
    floor(i / L + 1/2)) shares one beam set, and the groups differ."""
    from isac_mission.solution import Solution
    d, _, _ = px4_flight
    sol = Solution.load(d)
    L = int(sol.diagnostics["rate_points"])
    assert L > 1
    assert int(sol.diagnostics["beam_sub_slots"]) * L == int(sol.diagnostics["sub_slots"])
    group = np.floor(np.arange(sol.N) / L + 0.5).astype(int)
    for b in np.unique(group):
        idx = np.flatnonzero(group == b)
        assert_allclose(sol.w[idx], np.broadcast_to(sol.w[idx[0]], sol.w[idx].shape), atol=0)
        assert_allclose(sol.Rs[idx], np.broadcast_to(sol.Rs[idx[0]], sol.Rs[idx].shape), atol=0)
    changes = np.abs(np.diff(sol.w, axis=0)).max(axis=(1, 2)) > 0
    assert changes.sum() > 0.5 * (group[-1])


def test_loopback_flight_of_a_dynamics_aware_quick_plan_delivers_95_percent(px4_flight):
    from isac_mission.analysis.flown import review_flight
    from isac_mission.solution import Solution
    d, _, _ = px4_flight
    rep = review_flight(Solution.load(d), d / "flight.rrd")
    assert rep.ratio >= 0.95, rep
    assert rep.worst_margin_db >= -1.0, rep


def test_review_delivered_matches_the_recorded_rates(px4_flight):
    """review's delivered (quadrature along the track) against the recorder's own samples of the
    weighted sum rate (beams of slot round(t / slot_s) at the flown position), time-averaged
    over the plan window by the trapezoid rule on the telemetry times."""
    from isac_mission.flight.recording.common import FLIGHT_TIMELINE
    from isac_mission.flight.recording.read import read_rrd
    from isac_mission.solution import Solution
    d, _, _ = px4_flight
    r = run_isac_mission("review", d / "flight.rrd", "--text", timeout=300)
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stdout.splitlines() if "delivered vs planned" in ln)
    delivered, planned = (float(x) for x in line.split(":")[1].split("bps/Hz")[0].split("vs"))
    sol = Solution.load(d)
    assert_allclose(planned, sol.avg_weighted_sum_rate, atol=1e-3)
    data = read_rrd(d / "flight.rrd")
    rate = data.scalars("rates/sum", FLIGHT_TIMELINE)
    pt = data.scalars("mission/plan_time_s", FLIGHT_TIMELINE)
    plan_t = dict(zip(pt.times.tolist(), pt.values.tolist()))
    tv = np.array([(plan_t[t], v) for t, v in zip(rate.times.tolist(), rate.values.tolist())
                   if t in plan_t])
    lo, hi = -0.5 * sol.slot_s, (sol.N - 0.5) * sol.slot_s
    grid = np.linspace(lo, hi, 20001)
    independent = np.trapezoid(np.interp(grid, tv[:, 0], tv[:, 1]), grid) / (hi - lo)
    assert_allclose(delivered, independent, rtol=0.03)


def test_hover_plan_with_an_acceleration_limit_writes_the_transit_parameters(tmp_path):
    """A hover plan's transits (take-off -> hover point -> end) are flown by PX4 at MPC_ACC_HOR:
    with max_accel_mps2 set, mission.params holds it (and the speed limit) for upload to set."""
    from isac_mission.flight.params import read_params
    from isac_mission.model.scenario import load_scenario

    sc = load_scenario(QUICK_PX4)
    out = tmp_path / "hover"
    r = run_isac_mission("plan", QUICK_PX4, "--mode", "hover", "--out", out, timeout=600)
    assert r.returncode == 0, r.stderr
    params = read_params(out / "mission.params")
    names = {k: float(v[0]) for k, v in params.items()}
    assert_allclose(names["MPC_ACC_HOR"], sc.max_accel_mps2 / np.sqrt(2.0))   # per axis
    assert_allclose(names["MPC_XY_VEL_MAX"], min(sc.max_speed_mps, 20.0))
    manifest = json.loads((out / "manifest.json").read_text())
    assert "mission.params" in json.dumps(manifest)
