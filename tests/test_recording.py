"""Recording side (issue 6): plan.rrd and flight.rrd written with rerun, read back with rerun's reader."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest
import rerun as rr
from numpy.testing import assert_allclose

from isac_mission.model import channel
from isac_mission.flight import recording
from isac_mission.flight.link import TelemetrySample
from isac_mission.model.scenario import load_scenario
from isac_mission.solution import Solution

ROOT = Path(__file__).resolve().parents[1]
QUICK = ROOT / "missions" / "quick.toml"


def make_solution(gamma: float | None = None, seed: int = 0) -> Solution:
    """A deterministic Solution on quick.toml: a hand-made bent path and random beams."""
    sc = load_scenario(QUICK)
    N, K, M = sc.slots, sc.K, sc.M
    s = np.linspace(0.0, 1.0, N)
    q = sc.start_m + np.outer(s, sc.end_m - sc.start_m) + np.outer(np.sin(np.pi * s), [0.0, -60.0])
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((N, K, M)) + 1j * rng.standard_normal((N, K, M))
    w *= np.sqrt(0.3 / np.sum(np.abs(w) ** 2, axis=(1, 2)))[:, None, None]
    B = rng.standard_normal((N, M, 2)) + 1j * rng.standard_normal((N, M, 2))
    Rs = B @ np.conj(np.swapaxes(B, 1, 2))
    Rs *= 0.15 / np.trace(Rs, axis1=1, axis2=2).real[:, None, None]
    return Solution.build(sc, q, w, Rs, design="isac" if gamma is None else "comm-only",
                          mode="mobile", gamma=gamma, history=[0.5, 1.0, 1.1, 1.15])


def sample_at(sol: Solution, t: float, xy, alt: float, seq: int = 0,
              **kw) -> TelemetrySample:
    """A telemetry sample at local east/north ``xy`` [m], ``alt`` [m] above home."""
    lat0, lon0, h0 = sol.origin
    lat, lon, _ = pymap3d.enu2geodetic(float(xy[0]), float(xy[1]), alt, lat0, lon0, h0)
    fields = {"roll_rad": 0.0, "pitch_rad": 0.0, "yaw_rad": 0.0, "vx_mps": 0.0,
              "vy_mps": 0.0, "vz_mps": 0.0, **kw}
    return TelemetrySample(time_s=t, lat_deg=float(lat), lon_deg=float(lon), rel_alt_m=alt,
                           current_seq=seq, **fields)


@pytest.fixture(scope="module")
def sol() -> Solution:
    return make_solution()


@pytest.fixture(scope="module")
def plan(sol, tmp_path_factory):
    path = tmp_path_factory.mktemp("plan") / "plan.rrd"
    toml = QUICK.read_text()
    out = recording.record_plan(sol, path, scenario_text=toml, heatmap_step_m=20.0)
    assert out == path
    return path, recording.read_rrd(path), toml


DESIGN_PLAN_ENTITIES = ["world/users", "world/sensing_points", "world/uav/trajectory",
                        "world/uav/planned", "rates/sum", "world/beampattern", "solver/objective",
                        "scenario"]


def test_plan_entities_and_timelines(plan, sol):
    path, data, toml = plan
    assert rr.get_global_data_recording() is None      # explicit stream only
    assert data.application_id == recording.APPLICATION_ID
    for e in DESIGN_PLAN_ENTITIES:
        assert e in data.entities, e
    for k in range(sol.K):
        assert f"rates/user_{k}" in data.entities
    for j in range(sol.J):
        assert f"beampattern/point_{j}/gain_db" in data.entities
        assert f"beampattern/point_{j}/threshold_db" in data.entities
    assert {"slot", "iteration"} <= set(data.timelines)
    assert data.text("scenario") == toml
    # static geometry at z = 0 / altitude H
    users = np.array(data.static("world/users", "Points3D:positions"))
    assert_allclose(users[:, :2], sol.users, atol=1e-3)
    assert_allclose(users[:, 2], 0.0)
    assert data.static("world/users", "Points3D:labels") == [f"user {k}" for k in range(sol.K)]
    pts = np.array(data.static("world/sensing_points", "Points3D:positions"))
    assert_allclose(pts[:, :2], sol.targets, atol=1e-3)
    strip = np.array(data.static("world/uav/trajectory", "LineStrips3D:strips")[0])
    assert_allclose(strip[:, :2], sol.q, atol=1e-3)
    assert_allclose(strip[:, 2], sol.altitude_m)
    planned = data.component("world/uav/planned", "Points3D:positions", "slot")
    assert [t for t, _ in planned] == list(range(sol.N))
    assert_allclose(np.array([v[0] for _, v in planned])[:, :2], sol.q, atol=1e-3)


def test_plan_series_equal_solution(plan, sol):
    _, data, _ = plan
    for k in range(sol.K):
        s = data.scalars(f"rates/user_{k}")
        assert s.timeline == "slot"
        assert_allclose(s.times, np.arange(sol.N))
        assert_allclose(s.values, sol.rates[:, k], rtol=1e-12)
    s = data.scalars("rates/sum")
    assert_allclose(s.values, sol.rates @ sol.alpha, rtol=1e-12)
    for j in range(sol.J):
        g = data.scalars(f"beampattern/point_{j}/gain_db")
        t = data.scalars(f"beampattern/point_{j}/threshold_db")
        assert_allclose(g.times, np.arange(sol.N))
        assert_allclose(g.values, 10 * np.log10(sol.gains[:, j]), rtol=1e-12)
        assert_allclose(t.values, 10 * np.log10(sol.thresholds[:, j]), rtol=1e-12)
    obj = data.scalars("solver/objective")
    assert obj.timeline == "iteration"
    assert_allclose(obj.times, np.arange(len(sol.history)))
    assert_allclose(obj.values, sol.history)


def test_plan_heatmap_per_slot(plan, sol):
    _, data, _ = plan
    xs = np.array(data.static("world/beampattern", "grid_x_m"))
    ys = np.array(data.static("world/beampattern", "grid_y_m"))
    assert xs[0] == 300.0 and xs[-1] == 700.0 and ys[0] == 200.0 and ys[-1] == 700.0  # search area
    verts = data.static("world/beampattern", "Mesh3D:vertex_positions")
    assert len(verts) == xs.size * ys.size
    colors = data.component("world/beampattern", "Mesh3D:vertex_colors", "slot")
    frames = data.component("world/beampattern", "gain_db", "slot")
    assert [t for t, _ in colors] == list(range(sol.N))
    assert [t for t, _ in frames] == list(range(sol.N))
    # the stored dB grid is channel.py's a^H G a at q[n]; spot-check one slot
    n = 3
    gx, gy = np.meshgrid(xs, ys)
    a = channel.steering(sol.q[n], np.column_stack([gx.ravel(), gy.ravel()]), sol.antennas,
                         sol.spacing_wavelengths, sol.altitude_m)
    expect = 10 * np.log10(channel.beampattern_gains(a, sol.w[n], sol.Rs[n]))
    assert_allclose(np.array(frames[n][1]), expect, atol=1e-4)


def test_plan_review_text(plan, sol):
    path, _, _ = plan
    s = recording.summarize(path)
    assert s["kind"] == "plan" and s["slots"] == sol.N
    assert s["avg_sum_rate"] == pytest.approx(sol.avg_weighted_sum_rate, rel=1e-12)
    margin = 10 * np.log10(sol.gains) - 10 * np.log10(sol.thresholds)
    assert s["worst_margin_db"] == pytest.approx(margin.min(), abs=1e-9)
    assert s["heatmap_frames"] == sol.N
    text = recording.review_text(path)
    assert "slots" in text and str(sol.N) in text
    assert "average sum rate" in text and f"{sol.avg_weighted_sum_rate:.3f}" in text
    assert "worst sensing margin" in text and f"{margin.min():+.2f} dB" in text


def test_comm_only_logs_no_threshold(tmp_path):
    sol0 = make_solution(gamma=0.0)
    path = recording.record_plan(sol0, tmp_path / "plan.rrd", heatmap_step_m=50.0, blueprint=False)
    data = recording.read_rrd(path)
    assert not [e for e in data.entities if e.endswith("threshold_db")]
    assert "beampattern/point_0/gain_db" in data.entities
    assert data.text("scenario").startswith("{")      # JSON of solution.scenario
    assert recording.summarize(path)["worst_margin_db"] is None
    assert "n/a" in recording.review_text(path)


def test_flight_recording(sol, tmp_path):
    H, dt = sol.altitude_m, sol.slot_s
    t0 = 50.0
    path = tmp_path / "flight.rrd"
    with recording.FlightRecorder(path, sol, heatmap_step_m=50.0) as fr:
        # climb at the start point: before the mission start (plan clock not running)
        for i, alt in enumerate([10.0, 50.0, 80.0]):
            p = fr.log_sample(sample_at(sol, t0 - 3 + i, sol.q[0], alt, seq=1))
            assert p.plan_time_s is None and p.slot == 0
        assert fr.mission_start_s is None
        points = []
        for n in range(sol.N):              # on the planned path at the planned instants
            points.append(fr.log_sample(sample_at(sol, t0 + n * dt, sol.q[n], H, seq=n + 2,
                                                  yaw_rad=0.3, vx_mps=3.0, vy_mps=4.0)))
            if n == 0:
                assert fr.mission_start_s == t0
            fr.log_item_reached(n + 2, t0 + n * dt + 0.01)
            if n == 2:   # mid-way between slots 2 and 3 on the straight leg: on track, slot 3
                mid = fr.log_sample(sample_at(sol, t0 + 2.5 * dt, 0.5 * (sol.q[2] + sol.q[3]), H,
                                              seq=5))
        # off track: 20 m north of the last waypoint, after the end
        off = fr.log_sample(sample_at(sol, t0 + sol.N * dt, sol.q[-1] + [0.0, 20.0], H, seq=10))
    fr.close()                              # idempotent

    assert [p.slot for p in points] == list(range(sol.N))
    assert mid.slot == 3 and mid.tracking_error_m < 1e-3
    assert off.slot == sol.N - 1 and off.tracking_error_m == pytest.approx(20.0, abs=1e-3)

    data = recording.read_rrd(path)
    for e in ["world/uav/flown", "world/uav/trajectory", "world/uav/trail", "world/uav/vehicle",
              "mission/current_item", "tracking/error_m", "rates/sum", "world/beampattern",
              "world/users", "world/sensing_points", "beampattern/point_0/gain_db",
              "beampattern/point_0/threshold_db", "mission/item_reached"]:
        assert e in data.entities, e
    assert data.timelines == ["flight_time"]
    flown = data.component("world/uav/flown", "Points3D:positions", "flight_time")
    times = np.array([t for t, _ in flown])
    assert times.size == 3 + sol.N + 2 and np.all(np.diff(times) > 0)
    assert times[0] == pytest.approx(t0 - 3) and times[-1] == pytest.approx(t0 + sol.N * dt)
    last_on_track = np.array(flown[-2][1][0])   # the last waypoint (then the offset)
    assert_allclose(last_on_track[:2], sol.q[-1], atol=1e-2)   # float32 positions
    assert last_on_track[2] == H

    def at(entity):   # recorded scalar by flight time
        ser = data.scalars(entity)
        assert ser.timeline == "flight_time"
        return {round(t, 6): v for t, v in zip(ser.times.tolist(), ser.values.tolist())}

    # rates re-evaluated with the planned beams of the slot, at the flown positions
    rsum = at("rates/sum")
    rates_k = [at(f"rates/user_{k}") for k in range(sol.K)]
    gain1 = at("beampattern/point_1/gain_db")
    window_sums = []                  # weighted sum rates of the samples in the plan window
    for p in points + [mid, off]:
        n = p.slot
        h = channel.channels(p.position_m[:2], sol.users, sol.antennas, sol.spacing_wavelengths,
                             p.position_m[2], sol.ref_gain)
        r = channel.rates(h, sol.w[n], sol.Rs[n], sol.noise_w)
        assert_allclose([rk[round(p.time_s, 6)] for rk in rates_k], r, rtol=1e-12)
        assert rsum[round(p.time_s, 6)] == pytest.approx(r @ sol.alpha, rel=1e-12)
        window_sums.append(float(r @ sol.alpha))
    for n, p in enumerate(points):   # on the plan at the planned instants -> the plan's values
        assert_allclose([rk[round(p.time_s, 6)] for rk in rates_k], sol.rates[n], rtol=1e-5)
        assert gain1[round(p.time_s, 6)] == pytest.approx(10 * np.log10(sol.gains[n, 1]), abs=1e-4)

    err = at("tracking/error_m")
    assert all(err[round(p.time_s, 6)] < 1e-3 for p in points + [mid])
    assert err[round(off.time_s, 6)] == pytest.approx(20.0, abs=1e-3)
    cur = data.scalars("mission/current_item").values
    assert cur[-1] == 10.0
    colors = data.component("world/beampattern", "Mesh3D:vertex_colors", "flight_time")
    assert len(colors) == sol.N                 # one frame per slot change
    assert [v for _, v in data.component("mission/item_reached", "Scalars:scalars")] == \
        [[n + 2.0] for n in range(sol.N)]

    summ = recording.summarize(path)
    assert summ["kind"] == "flight" and summ["samples"] == times.size
    assert summ["flight_time_s"] == pytest.approx(3 + sol.N * dt)
    assert summ["max_tracking_error_m"] == pytest.approx(20.0, abs=1e-3)
    text = recording.review_text(path)
    assert summ["planned_avg_sum_rate"] == pytest.approx(sol.avg_weighted_sum_rate)
    # the plan window (plan clock in [0, N slot_s]) holds the on-track samples at the slot
    # instants, the mid-leg one and the offset one at t = N slot_s; not the three climb samples
    assert off.plan_time_s == pytest.approx(sol.N * dt)
    assert_allclose(summ["mission_avg_sum_rate"], np.mean(window_sums), rtol=1e-6)
    assert abs(summ["mission_avg_sum_rate"] - summ["avg_sum_rate"]) > 1e-3 * summ["avg_sum_rate"]
    assert f"{np.mean(window_sums):.3f} bps/Hz flown" in text
    for word in ("flight time", "slots", "sum rate, plan window", "planned", "worst sensing margin",
                 "largest tracking error", "20.00 m"):
        assert word in text, word


def test_two_recordings_coexist(sol, tmp_path):
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    fr = recording.FlightRecorder(a, sol, heatmap_step_m=100.0, blueprint=False)
    fr.log_sample(sample_at(sol, 1.0, sol.q[0], sol.altitude_m))
    recording.record_plan(sol, b, heatmap_step_m=100.0, blueprint=False)
    fr.log_sample(sample_at(sol, 2.0, sol.q[1], sol.altitude_m))
    fr.close()
    da, db = recording.read_rrd(a), recording.read_rrd(b)
    assert da.recording_id != db.recording_id
    assert "world/uav/flown" in da.entities and "world/uav/flown" not in db.entities
    assert "solver/objective" in db.entities and "solver/objective" not in da.entities
    assert da.scalars("rates/sum").values.size == 2
    with pytest.raises(RuntimeError):
        fr.log_sample(sample_at(sol, 3.0, sol.q[1], sol.altitude_m))


def test_attitude_quaternion_enu():
    from scipy.spatial.transform import Rotation

    # nose east (yaw 90 deg): body forward -> +x (east), body left -> +y (north), up -> +z
    R = Rotation.from_quat(recording.attitude_quaternion_xyzw(0.0, 0.0, math.pi / 2)).as_matrix()
    assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-12)
    assert_allclose(R @ [0, 1, 0], [0, 1, 0], atol=1e-12)
    # nose north, pitched up 10 deg: forward gains +z
    R = Rotation.from_quat(recording.attitude_quaternion_xyzw(0.0, math.radians(10), 0.0)).as_matrix()
    assert (R @ [1, 0, 0])[2] == pytest.approx(math.sin(math.radians(10)))


def test_open_viewer_without_display(monkeypatch, tmp_path):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert recording.open_viewer(tmp_path / "x.rrd") is False
    started = []
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(recording.read.subprocess, "Popen", lambda *a, **k: started.append(a[0]))
    assert recording.open_viewer(tmp_path / "x.rrd") is True
    assert started and started[0][-1] == str(tmp_path / "x.rrd")


def test_link_telemetry_sample_is_what_the_recorder_reads(sol):
    assert isinstance(sample_at(sol, 0.0, sol.q[0], 10.0), recording.TelemetryLike)


def test_hover_solution(tmp_path):
    sc = load_scenario(QUICK)
    rng = np.random.default_rng(3)
    w = rng.standard_normal((1, sc.K, sc.M)) * 0.1 + 0j
    hov = Solution.build(sc, [500.0, 450.0], w, np.eye(sc.M) * 0.01, design="isac", mode="hover")
    data = recording.read_rrd(recording.record_plan(hov, tmp_path / "plan.rrd", heatmap_step_m=50.0))
    assert_allclose(data.scalars("rates/sum").values, hov.weighted_sum_rates)
    assert "solver/objective" not in data.entities        # no history, nothing logged
    with recording.FlightRecorder(tmp_path / "f.rrd", hov, mission_start_s=0.0,
                                  heatmap_step_m=50.0) as fr:
        a = fr.log_sample(sample_at(hov, 1.0, [450.0, 525.0], 100.0))
        b = fr.log_sample(sample_at(hov, 100.0, [500.0, 450.0], 100.0))
    assert a.slot == b.slot == 0
    assert a.tracking_error_m == pytest.approx(math.hypot(50.0, 75.0), abs=1e-3)
    assert b.tracking_error_m < 1e-3
    assert recording.summarize(tmp_path / "f.rrd")["slots"] == 1


def test_start_item_and_empty_flight(sol, tmp_path):
    with recording.FlightRecorder(tmp_path / "f.rrd", sol, start_item_seq=2, start_radius_m=0.1,
                                  heatmap_step_m=100.0, blueprint=False) as fr:
        fr.log_sample(sample_at(sol, 9.0, sol.q[0] + [1.0, 0.0], sol.altitude_m))
        assert fr.mission_start_s is None          # 1 m off q[0] > start radius
        fr.log_item_reached(1, 9.5)
        assert fr.mission_start_s is None
        fr.log_item_reached(2, 10.0)
        assert fr.mission_start_s == 10.0
        p = fr.log_sample(sample_at(sol, 10.0 + 2 * sol.slot_s, sol.q[2], sol.altitude_m))
        assert p.slot == 2 and p.tracking_error_m < 1e-3
    with recording.FlightRecorder(tmp_path / "e.rrd", sol, heatmap_step_m=100.0):
        pass
    s = recording.summarize(tmp_path / "e.rrd")
    assert s["kind"] == "flight" and s["samples"] == 0 and s["avg_sum_rate"] is None
    assert "telemetry samples:      0" in recording.review_text(tmp_path / "e.rrd")


@pytest.mark.parametrize("antennas", [1, 2, 4, 16])
def test_ground_heat_map_gain_is_the_beampattern_gain_eq_9(antennas):
    """plan.rrd's heat map evaluates a^H (sum w w^H + R_s) a by Horner's rule on the beampattern
    polynomial; it must equal the direct quadratic form (channel.beampattern_gains) at every
    ground point, one antenna included (no lag terms)."""
    from types import SimpleNamespace
    from isac_mission.flight.recording.common import _ground_gains

    rng = np.random.default_rng(antennas)
    K, H, spacing = 3, 80.0, 0.5
    w = rng.normal(size=(K, antennas)) + 1j * rng.normal(size=(K, antennas))
    B = rng.normal(size=(antennas, antennas)) + 1j * rng.normal(size=(antennas, antennas))
    Rs = B @ B.conj().T
    sol = SimpleNamespace(w=w[None], Rs=Rs[None], antennas=antennas, spacing_wavelengths=spacing)
    q = np.array([410.0, 380.0])
    gx, gy = np.meshgrid(np.linspace(300, 700, 9), np.linspace(200, 700, 7))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    a = channel.steering(q, pts, antennas, spacing, H)
    assert_allclose(_ground_gains(sol, 0, pts, q, H), channel.beampattern_gains(a, w, Rs), rtol=1e-10)
