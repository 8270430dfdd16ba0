"""Scenario schema (docs/design.md): reference values, dB -> linear, errors that name the field."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from isac_mission import ScenarioError, load_scenario, parse_scenario

PAPER_USERS = [(370, 400), (380, 340), (420, 300), (470, 270), (530, 270), (580, 300),
               (620, 340), (630, 400)]


def test_paper_scenario_has_the_reference_values(paper):
    assert (paper.K, paper.M, paper.J, paper.slots) == (8, 12, 18, 25)
    assert_allclose(paper.users_m, PAPER_USERS)
    assert_allclose(paper.gamma, 5.011872336272725e-05, rtol=1e-12)   # 10^(-4.3), "-43 dBm"
    assert_allclose(paper.noise_w, 1e-14, rtol=1e-12)                  # -110 dBm
    assert_allclose(paper.ref_gain, 1e-6, rtol=1e-12)                  # -60 dB
    assert (paper.max_power_w, paper.altitude_m, paper.max_speed_mps) == (0.5, 100.0, 30.0)
    assert_allclose(paper.start_m, [450, 525])
    assert_allclose(paper.end_m, [550, 525])
    assert paper.slot_s == 1.0 and paper.max_step_m == 30.0
    # 6 x 3 grid over the strip, corners included
    assert_allclose(paper.targets_m[:, 0].min(), 450)
    assert_allclose(paper.targets_m[:, 0].max(), 550)
    assert sorted(set(paper.targets_m[:, 1])) == [590.0, 600.0, 610.0]
    assert len(set(paper.targets_m[:, 0])) == 6
    assert paper.search_grid().shape == (51 * 51, 2)


def test_quick_scenario_is_small(quick):
    assert (quick.K, quick.M, quick.J, quick.slots) == (3, 6, 6, 8)


def test_minus_infinity_gamma_means_no_sensing(quick_toml):
    d = copy.deepcopy(quick_toml)
    d["radio"]["gamma_db"] = -math.inf
    sc = parse_scenario(d)
    assert sc.gamma == 0.0 and sc.gamma_db == -math.inf


def test_replace_updates_linear_value_and_recorded_source(quick):
    sc = quick.replace(gamma_db=-50.0, antennas=8)
    assert_allclose(sc.gamma, 1e-5)
    assert sc.M == 8
    assert sc.to_dict()["radio"]["gamma_db"] == pytest.approx(-50.0)
    assert sc.to_dict()["radio"]["antennas"] == 8
    assert quick.to_dict()["radio"]["antennas"] == 6          # the original is untouched


def test_search_defaults_to_a_box_around_everything(quick_toml):
    d = copy.deepcopy(quick_toml)
    del d["search"]
    sc = parse_scenario(d)
    pts = np.vstack([sc.users_m, sc.targets_m, sc.start_m, sc.end_m])
    assert sc.search_x_m[0] < pts[:, 0].min() and sc.search_x_m[1] > pts[:, 0].max()
    assert sc.search_y_m[0] < pts[:, 1].min() and sc.search_y_m[1] > pts[:, 1].max()


def test_explicit_sensing_points(quick_toml):
    d = copy.deepcopy(quick_toml)
    d["sensing"] = {"points_m": [[500.0, 600.0], [510.0, 600.0]]}
    assert_allclose(parse_scenario(d).targets_m, [[500, 600], [510, 600]])


@pytest.mark.parametrize("edit, field, phrase", [
    (lambda d: d["radio"].__setitem__("antennas", 0), "radio.antennas", "must be >= 1"),
    (lambda d: d["radio"].__setitem__("antenas", 3), "radio.antenas", "unknown key"),
    (lambda d: d["radio"].__setitem__("antennas", "six"), "radio.antennas", "integer"),
    (lambda d: d["radio"].__setitem__("max_power_w", -1.0), "radio.max_power_w", "must be >= 1e-06"),
    (lambda d: d["uav"].__setitem__("slots", 0), "uav.slots", "must be >= 1"),
    (lambda d: d["uav"].__setitem__("start_m", [1.0]), "uav.start_m", "pair"),
    (lambda d: d["uav"].__setitem__("start_m", [5000.0, 0.0]), "uav.start_m", "outside search.area_m"),
    (lambda d: d["uav"].__setitem__("end_m", [0.0, -900.0]), "uav.end_m", "outside search.area_m"),
    (lambda d: d["users"][1].__setitem__("weight", -2.0), "users[1].weight", "must be >= 0"),
    (lambda d: d.__setitem__("users", []), "users", "at least 1"),
    (lambda d: d["sensing"].pop("grid"), "sensing", "area_m and grid"),
    (lambda d: d["sensing"].__setitem__("grid", [0, 2]), "sensing", "grid"),
    (lambda d: d["search"].__setitem__("step_m", 0.0), "search.step_m", "must be >= 0.01 (MIN_SEARCH_STEP_M)"),
    (lambda d: d.pop("origin"), "origin", "missing"),
    (lambda d: d["origin"].__setitem__("lat_deg", 95.0), "origin.lat_deg", "<= 90"),
])
def test_invalid_scenario_names_the_field(quick_toml, edit, field, phrase):
    d = copy.deepcopy(quick_toml)
    edit(d)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(d)
    msg = str(info.value)
    assert f"{field}:" in msg, msg
    assert phrase in msg, msg


def test_unreadable_and_non_toml_files(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(bad)
