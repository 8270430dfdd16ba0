"""Figures: each function writes one sane PNG from a small deterministic Solution (no solver)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission.model import channel
from isac_mission.analysis import plots
from isac_mission.model.scenario import load_scenario
from isac_mission.solution import Solution

QUICK = Path(__file__).resolve().parents[1] / "missions" / "quick.toml"


def _beams(rng, N, K, M, pw=0.3, ps=0.15):
    w = rng.standard_normal((N, K, M)) + 1j * rng.standard_normal((N, K, M))
    w *= np.sqrt(pw / np.sum(np.abs(w) ** 2, axis=(1, 2)))[:, None, None]
    B = rng.standard_normal((N, M, 2)) + 1j * rng.standard_normal((N, M, 2))
    Rs = B @ np.conj(np.swapaxes(B, 1, 2))
    Rs *= ps / np.trace(Rs, axis1=1, axis2=2).real[:, None, None]
    return w, Rs


@pytest.fixture(scope="module")
def sc():
    return load_scenario(QUICK)


@pytest.fixture(scope="module")
def mobile(sc):
    N = sc.slots
    s = np.linspace(0.0, 1.0, N)
    q = sc.start_m + np.outer(s, sc.end_m - sc.start_m) + np.outer(np.sin(np.pi * s), [0.0, -60.0])
    w, Rs = _beams(np.random.default_rng(1), N, sc.K, sc.M)
    return Solution.build(sc, q, w, Rs, design="isac", mode="mobile",
                          history=[0.8, 1.2, 1.3, 1.31])


@pytest.fixture(scope="module")
def hover(sc):
    w, Rs = _beams(np.random.default_rng(2), 1, sc.K, sc.M)
    return Solution.build(sc, [500.0, 450.0], w, Rs, design="isac", mode="hover")


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def check_png(path, expected: Path) -> None:
    assert Path(path) == expected and expected.is_file()
    w, h = png_size(expected)
    assert 300 <= w <= 2000 and 250 <= h <= 1200, (w, h)
    assert expected.stat().st_size > 5_000


def test_ground_beampattern_uses_channel(hover):
    xs, ys = np.array([400.0, 500.0, 600.0]), np.array([300.0, 600.0])
    g = plots.ground_beampattern(hover, 0, xs, ys)
    assert g.shape == (2, 3)
    a = channel.steering(hover.q[0], np.array([[600.0, 300.0]]), hover.antennas,
                         hover.spacing_wavelengths, hover.altitude_m)
    assert g[0, 2] == pytest.approx(channel.beampattern_gains(a, hover.w[0], hover.Rs[0])[0])
    # at the sensing points the grid values are the Solution's gains
    gt = np.array([plots.ground_beampattern(hover, 0, [x], [y])[0, 0] for x, y in hover.targets])
    assert_allclose(gt, hover.gains[0], rtol=1e-10)
    xs2, ys2 = plots.heatmap_grid(hover, step_m=50.0)
    assert xs2[0] == 300.0 and xs2[-1] == 700.0 and ys2[-1] == 700.0


def test_plot_hover_map(hover, tmp_path):
    gx = np.linspace(300.0, 700.0, 17)
    gy = np.linspace(200.0, 700.0, 21)
    X, Y = np.meshgrid(gx, gy)
    # synthetic Gamma_max map: peaks above the sensing strip, zero (infeasible) far away
    gmap = 10 ** (-3.4) * np.exp(-((X - 500) ** 2 + (Y - 600) ** 2) / 2e4)
    gmap[gmap < 1e-7] = 0.0
    out = plots.plot_hover_map(hover, tmp_path / "hover.png", grid_x_m=gx, grid_y_m=gy,
                               gamma_max_map=gmap, scenario_gamma=5e-5,
                               optima_m=[(470.0, 450.0), (530.0, 450.0)])
    check_png(out, tmp_path / "hover.png")
    w, h = png_size(out)
    assert w > h          # two panels side by side
    # without a map: layout + beampattern only
    check_png(plots.plot_hover_map(hover, tmp_path / "h2.png", grid_x_m=gx, grid_y_m=gy),
              tmp_path / "h2.png")


def test_plot_trajectory(mobile, hover, tmp_path):
    other = Solution.build(load_scenario(QUICK), np.linspace(mobile.start_m, mobile.end_m, 8),
                           mobile.w, mobile.Rs, design="straight", mode="mobile")
    out = plots.plot_trajectory({"ISAC": mobile, "straight flight": other}, tmp_path / "traj.png")
    check_png(out, tmp_path / "traj.png")


def test_plot_convergence(mobile, hover, tmp_path):
    check_png(plots.plot_convergence(mobile, tmp_path / "conv.png"), tmp_path / "conv.png")
    # no history: still a figure
    check_png(plots.plot_convergence(hover, tmp_path / "c0.png"), tmp_path / "c0.png")


def test_plot_beampattern_slot(mobile, tmp_path):
    out = plots.plot_beampattern_slot(mobile, 3, tmp_path / "sub" / "bp3.png", step_m=20.0)
    check_png(out, tmp_path / "sub" / "bp3.png")
    with pytest.raises(IndexError):
        plots.plot_beampattern_slot(mobile, mobile.N, tmp_path / "x.png")


def test_plot_sweep(tmp_path):
    rows = []
    for design, base in (("isac", 6.0), ("fly-hover-fly", 5.5), ("straight", 4.0)):
        for g in (-60.0, -50.0, -43.0, -37.0, -34.0):
            feasible = not (design == "straight" and g >= -37.0) and g < -34.0
            rows.append({"design": design, "gamma_db": g, "feasible": feasible,
                         "avg_weighted_sum_rate": base - 0.05 * (g + 60) if feasible else math.nan})
    rows.append({"design": "isac", "gamma_db": -math.inf, "feasible": True,
                 "avg_weighted_sum_rate": 6.5})
    out = plots.plot_sweep(rows, tmp_path / "sweep.png", x="gamma_db", xlabel="Γ [dB]")
    check_png(out, tmp_path / "sweep.png")
    rows_m = [{"design": d, "antennas": m, "feasible": True, "avg_weighted_sum_rate": m / 3 + i}
              for i, d in enumerate(("isac", "straight")) for m in (8, 12, 16)]
    check_png(plots.plot_sweep(rows_m, tmp_path / "m.png", x="antennas", xlabel="M"),
              tmp_path / "m.png")


def test_plot_hover_locations(hover, tmp_path):
    rows = [{"gamma_db": g, "x_m": 500.0 + s * dx, "y_m": y}
            for g, dx, y in ((-math.inf, 90.0, 400.0), (-60.0, 80.0, 420.0), (-43.0, 50.0, 490.0),
                             (-37.0, 20.0, 540.0))
            for s in (-1, 1)]
    rows.append({"gamma_db": -30.0, "x_m": math.nan, "y_m": math.nan})   # infeasible: skipped
    check_png(plots.plot_hover_locations(rows, tmp_path / "loc.png", solution=hover),
              tmp_path / "loc.png")
    check_png(plots.plot_hover_locations(rows, tmp_path / "loc2.png", users_m=hover.users,
                                         sensing_area_m=((460, 540), (590, 610))),
              tmp_path / "loc2.png")
