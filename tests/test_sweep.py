"""Sweeps (issue 7): local pool and Dask cluster give the same CSV, resume, failures, trends.

Kept small for a shared 2-core machine: quick.toml, hover mode at three Gamma values (one
local sweep and one Dask sweep, shared by the tests through module fixtures), the mobile sweep
at two values (marked slow).
"""

from __future__ import annotations

import math
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission.analysis import sweep as sw
from isac_mission.errors import ScenarioError
from isac_mission.planning.placement import HOVER_DESIGNS

GAMMAS = [-45.0, -40.0, -37.0]


def _centre(sc) -> np.ndarray:
    (x0, x1), (y0, y1) = sw._sensing_box(sc)
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2])


def _by(rows, design):
    return sorted((r for r in rows if r["design"] == design), key=lambda r: r["value"])


@pytest.fixture(scope="module")
def local_hover(quick, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep_local")
    res = sw.run_sweep(quick, "gamma", GAMMAS, mode="hover", out_dir=out, workers=2)
    return res


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None)
    try:
        yield cluster
    finally:
        cluster.close()


# ------------------------------------------------------------------------------ unit level
def test_parse_values():
    assert sw.parse_values("gamma", None) == [-70.0, -60.0, -50.0, -45.0, -43.0, -40.0, -37.0]
    assert sw.parse_values("antennas", "") == [8, 10, 12, 14, 16, 18, 20, 24, 28, 32]
    assert sw.parse_values("gamma", "-60, -inf,-42.5,-60") == [-60.0, -math.inf, -42.5]
    assert sw.parse_values("antennas", "8,12,16.0") == [8, 12, 16]
    for kind, text in (("gamma", "abc"), ("gamma", "inf"), ("gamma", "nan"),
                       ("antennas", "0"), ("antennas", "8.5"), ("antennas", "x"),
                       ("gamma", " , "), ("speed", "1")):
        with pytest.raises(ScenarioError):
            sw.parse_values(kind, text)


def test_point_names_and_tokens():
    assert sw.point_name("gamma", -43.0, "hover", "isac") == "gamma=-43_hover_isac"
    assert sw.point_name("gamma", -42.5, "mobile", "fly-hover-fly") == "gamma=-42.5_mobile_fly-hover-fly"
    assert sw.point_name("gamma", -math.inf, "hover", "comm-only") == "gamma=-inf_hover_comm-only"
    assert sw.point_name("antennas", 16, "mobile", "straight") == "antennas=16_mobile_straight"


def test_scenario_pickles_and_fingerprint(quick):
    sc = pickle.loads(pickle.dumps(quick.replace(gamma_db=-40.0)))
    assert sc.gamma_db == pytest.approx(-40.0) and sc.source["radio"]["gamma_db"] == pytest.approx(-40.0)
    # the swept field is not part of the fingerprint, everything else is
    fp = sw.fingerprint(quick, "gamma", "hover", "fast")
    assert sw.fingerprint(sc, "gamma", "hover", "fast") == fp
    assert sw.fingerprint(sc, "antennas", "hover", "fast") != fp
    assert sw.fingerprint(quick, "gamma", "mobile", "fast") != fp
    assert sw.fingerprint(quick, "gamma", "hover", "sdr") != fp
    assert sw.fingerprint(quick.replace(antennas=8), "gamma", "hover", "fast") != fp


def test_csv_format_is_deterministic():
    row = dict(kind="gamma", value=-43.0, gamma_db=-43.0, antennas=6, mode="hover", design="isac",
               method="fast", feasible=True, avg_weighted_sum_rate=0.1 + 0.2, iterations=3,
               min_sensing_gain_db=-43.0000001, x_m=450.0, y_m=425.0,
               optima_m=[[450.0, 425.0], [550.0, 425.0]], start="cold", reason="", solve_s=1.25)
    bad = dict(row, value=-30.0, gamma_db=-30.0, feasible=False, avg_weighted_sum_rate=math.nan,
               iterations=None, min_sensing_gain_db=math.nan, x_m=None, y_m=None, optima_m=[],
               reason="no location meets Gamma, see (500.0, 600.0) m")
    comm = dict(row, design="comm-only", value=-math.inf, gamma_db=-math.inf)
    text = sw.csv_text([bad, row, comm])
    lines = text.splitlines()
    assert lines[0] == ",".join(sw.COLUMNS) and lines[0].endswith(",solve_s")
    assert lines[1].startswith("gamma,-inf,-inf,6,hover,comm-only")
    assert "0.30000000000000004" in lines[2] and "450.0 425.0;550.0 425.0" in lines[2]
    assert lines[3].startswith("gamma,-30.0,-30.0,6,hover,isac,fast,false,,,,,,,cold,\"no location")
    assert sw.csv_text([comm, row, bad]) == text              # order of input does not matter
    assert "solve_s" not in sw.strip_timing(text) and sw.strip_timing(text).count("\n") == 4


# ------------------------------------------------------------------------------ local pool
def test_local_hover_sweep_writes_csv_and_figures(local_hover, quick):
    res = local_hover
    assert res.csv_path.name == "sweep.csv" and res.csv_path.exists()
    names = sorted(p.name for p in res.figure_paths)
    assert names == ["hover_locations.png", "sweep_gamma.png"]
    for p in res.figure_paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(res.rows) == len(GAMMAS) * len(HOVER_DESIGNS)
    assert res.plans_run == len(GAMMAS) + 2          # comm-only and sensing-only planned once
    assert sorted(p.stem for p in (res.out_dir / "points").glob("*.json")) == sorted(
        sw.point_name("gamma", g, "hover", d) for g in GAMMAS for d in HOVER_DESIGNS)
    rows = sw.read_csv(res.csv_path)
    assert [(r["value"], r["design"]) for r in rows] == [
        (g, d) for g in GAMMAS for d in HOVER_DESIGNS]
    assert all(r["feasible"] and r["reason"] == "" for r in rows)
    assert all(r["antennas"] == quick.antennas and r["mode"] == "hover" for r in rows)
    # the CSV is what the result holds
    assert sw.csv_text(res.rows) == res.csv_path.read_text()
    text = "\n".join(res.lines())
    assert "isac" in text and "comm-only" in text and "sensing-only" in text
    # sensing holds where enforced
    for r in _by(rows, "isac"):
        assert r["min_sensing_gain_db"] >= r["gamma_db"] - 1e-4


def test_local_sweep_matches_single_runs(local_hover, quick):
    from isac_mission.planning.placement import plan_hover
    rows = local_hover.rows
    # the solver is history-free (conic: warm_start=False): a point solved here, after other
    # solves in this process, equals the one a pool worker solved, to the last digit
    for g in (-40.0, -37.0):
        sol = plan_hover(quick.replace(gamma_db=g), "isac", workers=1)
        (r,) = [r for r in rows if r["design"] == "isac" and r["value"] == g]
        if r["start"] != "cold":            # continuation found better: never worse than cold
            assert r["avg_weighted_sum_rate"] > sol.avg_weighted_sum_rate
            continue
        assert_allclose(r["avg_weighted_sum_rate"], sol.avg_weighted_sum_rate, rtol=1e-12)
        assert_allclose([r["x_m"], r["y_m"]], sol.q[0])
        assert r["iterations"] == sol.iterations
    sol = plan_hover(quick, "sensing-only", workers=1)
    for r in _by(rows, "sensing-only"):
        assert_allclose(r["avg_weighted_sum_rate"], sol.avg_weighted_sum_rate, atol=1e-12)
        assert_allclose([r["x_m"], r["y_m"]], sol.q[0])


def test_paper_trends_on_quick(local_hover, quick):
    """Sum rate non-increasing in Gamma; the hover point approaches the sensing area."""
    isac = _by(local_hover.rows, "isac")
    rates = np.array([r["avg_weighted_sum_rate"] for r in isac])
    assert np.all(np.diff(rates) <= 1e-6 * rates[:-1]), rates
    comm = _by(local_hover.rows, "comm-only")
    assert len({r["avg_weighted_sum_rate"] for r in comm}) == 1      # does not depend on Gamma
    assert comm[0]["avg_weighted_sum_rate"] >= rates.max() * (1 - 1e-6)
    c = _centre(quick)
    dist = np.array([min(np.linalg.norm(np.asarray(o) - c) for o in r["optima_m"]) for r in isac])
    assert np.all(np.diff(dist) <= 1e-9), dist
    assert dist[-1] < dist[0]


# ------------------------------------------------------------------------------ Dask
def test_dask_sweep_gives_the_same_csv(local_hover, quick, dask_cluster, tmp_path):
    res = sw.run_sweep(quick, "gamma", GAMMAS, mode="hover", out_dir=tmp_path,
                       dask_address=dask_cluster.scheduler_address)
    assert res.backend.startswith("Dask cluster") and res.plans_run == len(GAMMAS) + 2
    local = local_hover.csv_path.read_text()
    remote = res.csv_path.read_text()
    assert sw.strip_timing(remote) == sw.strip_timing(local)          # byte for byte
    assert sorted(p.name for p in res.figure_paths) == ["hover_locations.png", "sweep_gamma.png"]


def test_dask_unreachable_scheduler(quick, tmp_path):
    pytest.importorskip("distributed")
    from isac_mission.errors import LinkError
    with pytest.raises(LinkError, match="Dask scheduler"):
        sw.run_sweep(quick, "gamma", [-37.0], mode="hover", out_dir=tmp_path,
                     designs=("isac",), dask_address="tcp://127.0.0.1:9", dask_timeout_s=2.0)


# ------------------------------------------------------------------------------ resume
def test_resume_recomputes_only_the_missing_point(local_hover, quick, tmp_path):
    out = tmp_path / "sweep"
    shutil.copytree(local_hover.out_dir, out)
    pdir = out / "points"
    gone = sw.point_name("gamma", -37.0, "hover", "isac")
    (pdir / f"{gone}.json").unlink()
    before = {p.name: p.stat().st_mtime_ns for p in pdir.glob("*.json")}
    res = sw.run_sweep(quick, "gamma", GAMMAS, mode="hover", out_dir=out, workers=2)
    assert res.computed == [gone] and res.plans_run == 1
    assert len(res.reused) == len(GAMMAS) * len(HOVER_DESIGNS) - 1
    after = {p.name: p.stat().st_mtime_ns for p in pdir.glob("*.json")}
    assert {k: after[k] for k in before} == before                    # others untouched
    assert f"{gone}.json" in after
    assert sw.strip_timing(res.csv_path.read_text()) == sw.strip_timing(
        local_hover.csv_path.read_text())

    # a Gamma-independent point is copied from its sibling, no planner run at all
    (pdir / f"{sw.point_name('gamma', -40.0, 'hover', 'comm-only')}.json").unlink()
    res2 = sw.run_sweep(quick, "gamma", GAMMAS, mode="hover", out_dir=out, workers=2)
    assert res2.plans_run == 0 and res2.computed == []
    assert res2.csv_path.read_text() == res.csv_path.read_text()

    # a different scenario in the same folder does not reuse these points
    other = sw.run_sweep(quick.replace(max_speed_mps=29.0), "gamma", [-37.0], mode="hover",
                         out_dir=out, designs=("sensing-only",), workers=1)
    assert other.plans_run == 1 and any("another sweep" in n for n in other.notes)


def test_cli_sweep_resumes(local_hover, tmp_path):
    from typer.testing import CliRunner
    from isac_mission.cli import app
    out = tmp_path / "cli"
    shutil.copytree(local_hover.out_dir, out)
    runner = CliRunner()
    r = runner.invoke(app, ["sweep", "gamma", str(Path(__file__).parents[1] / "missions" / "quick.toml"),
                            "--values", ",".join(map(str, GAMMAS)), "--mode", "hover",
                            "--out", str(out), "--workers", "1"])
    assert r.exit_code == 0, r.output
    assert "0 planner run(s)" in r.output and "sweep.csv" in r.output
    assert (out / "sweep.csv").read_text() == local_hover.csv_path.read_text()


# ------------------------------------------------------------------------------ failures
def test_infeasible_point_is_a_row_and_the_rest_continue(quick, tmp_path):
    res = sw.run_sweep(quick, "gamma", [-37.0, -30.0], mode="hover", out_dir=tmp_path,
                       designs=("isac", "sensing-only"), workers=2)
    rows = {(r["value"], r["design"]): r for r in sw.read_csv(res.csv_path)}
    bad = rows[(-30.0, "isac")]
    assert bad["feasible"] is False and "largest feasible Gamma" in bad["reason"]
    assert math.isnan(bad["avg_weighted_sum_rate"]) and bad["x_m"] is None
    assert rows[(-37.0, "isac")]["feasible"] and rows[(-37.0, "isac")]["reason"] == ""
    assert rows[(-30.0, "sensing-only")]["feasible"]
    data = sw.read_point(tmp_path / "points" / f"{sw.point_name('gamma', -30.0, 'hover', 'isac')}.json")
    assert data["status"] == "infeasible"
    assert any("no" in line and "-30" in line for line in res.lines())
    # an infeasible point is a final answer: not re-planned on resume
    again = sw.run_sweep(quick, "gamma", [-37.0, -30.0], mode="hover", out_dir=tmp_path,
                         designs=("isac", "sensing-only"), workers=2)
    assert again.plans_run == 0


def test_unexpected_error_is_a_row_and_is_retried(quick, tmp_path, monkeypatch):
    import isac_mission.planning.placement as placement
    real = placement.plan_hover

    def flaky(sc, design="isac", **kw):
        if design == "sensing-only":
            raise RuntimeError("solver exploded")
        return real(sc, design, **kw)

    monkeypatch.setattr(placement, "plan_hover", flaky)
    res = sw.run_sweep(quick, "gamma", [-37.0], mode="hover", out_dir=tmp_path,
                       designs=("isac", "sensing-only"), workers=1)        # in this process
    rows = {r["design"]: r for r in res.rows}
    assert rows["sensing-only"]["feasible"] is False
    assert rows["sensing-only"]["reason"] == "RuntimeError: solver exploded"
    assert rows["isac"]["feasible"]
    data = sw.read_point(tmp_path / "points" / f"{sw.point_name('gamma', -37.0, 'hover', 'sensing-only')}.json")
    assert data["status"] == "error" and "RuntimeError" in data["traceback"]
    monkeypatch.setattr(placement, "plan_hover", real)
    res2 = sw.run_sweep(quick, "gamma", [-37.0], mode="hover", out_dir=tmp_path,
                        designs=("isac", "sensing-only"), workers=1)
    assert res2.computed == [sw.point_name("gamma", -37.0, "hover", "sensing-only")]
    assert all(r["feasible"] for r in res2.rows)


def test_antennas_sweep_small(quick, tmp_path):
    res = sw.run_sweep(quick, "antennas", [4, 6], mode="hover", out_dir=tmp_path,
                       designs=("sensing-only",), workers=2)
    assert [p.name for p in res.figure_paths] == ["sweep_antennas.png"]
    rows = sw.read_csv(res.csv_path)
    assert [(r["value"], r["antennas"]) for r in rows] == [(4, 4), (6, 6)]
    assert all(r["gamma_db"] == pytest.approx(quick.gamma_db) for r in rows)
    # more antennas, a better sensing-only beampattern
    assert rows[1]["min_sensing_gain_db"] >= rows[0]["min_sensing_gain_db"] - 1e-6
    assert not any("paper" in n for n in res.notes)       # no paper figure sweeps M in hover


def test_auto_sweep_records_each_point_under_its_resolved_method(quick, tmp_path):
    res = sw.run_sweep(quick, "antennas", [6, 24], mode="hover", out_dir=tmp_path,
                       designs=("sensing-only",), method="auto", workers=1)
    rows = sw.read_csv(res.csv_path)
    assert [(r["antennas"], r["method"]) for r in rows] == [(6, "fast"), (24, "columns")]
    assert res.plans_run == 2
    # the M = 6 point is a fast point: a fast sweep reuses it, and so does auto again
    again = sw.run_sweep(quick, "antennas", [6], mode="hover", out_dir=tmp_path,
                         designs=("sensing-only",), method="fast", workers=1)
    assert again.plans_run == 0 and len(again.reused) == 1
    both = sw.run_sweep(quick, "antennas", [6, 24], mode="hover", out_dir=tmp_path,
                        designs=("sensing-only",), method="auto", workers=1)
    assert both.plans_run == 0 and len(both.reused) == 2


# ------------------------------------------------------------------------------ mobile
@pytest.mark.slow
def test_mobile_sweep_matches_plan_mobile(quick, tmp_path):
    traj = pytest.importorskip("isac_mission.planning.trajectory")
    values = [-45.0, -40.0]
    res = sw.run_sweep(quick, "gamma", values, mode="mobile", out_dir=tmp_path, workers=2,
                       designs=("isac", "fly-hover-fly", "straight"))
    assert sorted(p.name for p in res.figure_paths) == ["sweep_gamma.png"]
    rows = sw.read_csv(res.csv_path)
    assert [(r["value"], r["design"]) for r in rows] == [
        (g, d) for g in values for d in ("isac", "fly-hover-fly", "straight")]
    assert all(r["feasible"] for r in rows), [r["reason"] for r in rows]
    for g in values:
        sc = quick.replace(gamma_db=g)
        for d in ("isac", "fly-hover-fly", "straight"):
            sol = traj.plan_mobile(sc, d, workers=1)
            (r,) = [r for r in rows if r["value"] == g and r["design"] == d]
            assert_allclose(r["avg_weighted_sum_rate"], sol.avg_weighted_sum_rate, rtol=1e-12)
    fhf = _by(rows, "fly-hover-fly")
    assert all(r["x_m"] is not None for r in fhf)
    for design in ("isac", "fly-hover-fly"):
        rr = [r["avg_weighted_sum_rate"] for r in _by(rows, design)]
        assert rr[1] <= rr[0] * (1 + 1e-6), (design, rr)
    # (straight flight is left out: on quick.toml its per-slot SCA reaches a better local
    # optimum at -40 dB than at -45 dB, which a global optimum could not; reported upstream)


def test_small_mobile_sweep_matches_plan_mobile(quick, tmp_path):
    """Default-set representative of the slow mobile sweep: the same path (mobile rows planned in
    a local pool, CSV, figure), on quick.toml with 4 slots and the straight-flight design only."""
    from isac_mission.planning import trajectory as traj
    sc = quick.replace(slots=4)                                   # 4 s slots, 120 m steps
    values = [-45.0, -40.0]
    res = sw.run_sweep(sc, "gamma", values, mode="mobile", out_dir=tmp_path, workers=2,
                       designs=("straight",))
    assert [p.name for p in res.figure_paths] == ["sweep_gamma.png"]
    rows = sw.read_csv(res.csv_path)
    assert [(r["value"], r["design"], r["feasible"]) for r in rows] == \
        [(g, "straight", True) for g in values]
    for g, r in zip(values, rows):
        sol = traj.plan_mobile(sc.replace(gamma_db=g), "straight", workers=1)
        assert sol.N == 4
        assert_allclose(r["avg_weighted_sum_rate"], sol.avg_weighted_sum_rate, rtol=1e-12)


def test_planner_workers_not_nested(quick, tmp_path, monkeypatch):
    """Parallel sweep: the planner inside a point gets workers=1; a lone point gets them all."""
    import isac_mission.planning.placement as placement
    from isac_mission.errors import InfeasibleProblem

    def fake(sc, design="isac", *, method="fast", workers=None, **kw):
        raise InfeasibleProblem(f"fake planner: workers={workers}")

    monkeypatch.setattr(placement, "plan_hover", fake)         # fork: the pool inherits it
    res = sw.run_sweep(quick, "gamma", [-50.0, -45.0], mode="hover", out_dir=tmp_path / "pool",
                       designs=("isac",), workers=2, figures=False)
    assert res.backend.startswith("a local pool of 2")
    assert [r["reason"] for r in res.rows] == ["fake planner: workers=1"] * 2
    res = sw.run_sweep(quick, "gamma", [-50.0], mode="hover", out_dir=tmp_path / "one",
                       designs=("isac",), workers=2, figures=False)
    assert res.backend == "this process" and res.rows[0]["reason"] == "fake planner: workers=2"
    assert res.figure_paths == [] and res.csv_path.exists()
