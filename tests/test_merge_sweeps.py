"""benchmarks/merge_sweeps.py: one sweep's CSVs run in parts merge into one curve."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from isac_mission.analysis import sweep as sw

ROOT = Path(__file__).resolve().parents[1]
FIG = ROOT / "benchmarks" / "figures"


def _merge_module():
    spec = importlib.util.spec_from_file_location("merge_sweeps",
                                                  ROOT / "benchmarks" / "merge_sweeps.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_parts_of_one_sweep_merge_and_the_later_run_wins(tmp_path):
    ms = _merge_module()
    rows = sw.read_csv(FIG / "quick_antennas_hover_sweep.csv")
    low = [r for r in rows if r["value"] <= 8]
    high = [dict(r) for r in rows if r["value"] >= 8]
    for r in high:                       # the recomputed overlap point differs a little
        if r["value"] == 8 and r["design"] == "isac":
            r["avg_weighted_sum_rate"] *= 1.001
    sw.write_csv(low, tmp_path / "a.csv")
    sw.write_csv(high, tmp_path / "b.csv")
    merged, notes = ms.merge([tmp_path / "a.csv", tmp_path / "b.csv"])
    assert len(merged) == len(rows)
    keyed = {(r["value"], r["design"]): r["avg_weighted_sum_rate"] for r in merged}
    original = {(r["value"], r["design"]): r["avg_weighted_sum_rate"] for r in rows}
    assert keyed[8, "isac"] == pytest.approx(original[8, "isac"] * 1.001, rel=1e-12)
    assert all(keyed[k] == pytest.approx(v, rel=1e-12) for k, v in original.items()
               if k != (8, "isac"))
    assert sum(1 for n in notes if "+0.10000 %" in n) == 1
    assert len(notes) == sum(1 for r in low if r["value"] == 8)


def test_rows_of_another_sweep_are_refused(tmp_path, capsys):
    ms = _merge_module()
    out = tmp_path / "m.csv"
    code = ms.main([str(FIG / "quick_antennas_hover_sweep.csv"),
                    str(FIG / "quick_antennas_mobile_sweep.csv"), "--out", str(out)])
    assert code == 2 and not out.exists()
    assert "is of sweep" in capsys.readouterr().err


def test_merged_sweep_is_drawn_when_asked(tmp_path):
    ms = _merge_module()
    rows = sw.read_csv(FIG / "quick_antennas_hover_sweep.csv")
    sw.write_csv([r for r in rows if r["value"] <= 8], tmp_path / "a.csv")
    sw.write_csv([r for r in rows if r["value"] >= 8], tmp_path / "b.csv")
    png = tmp_path / "merged_antennas.png"
    code = ms.main([str(tmp_path / "a.csv"), str(tmp_path / "b.csv"),
                    "--out", str(tmp_path / "m.csv"), "--png", str(png)])
    assert code == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(sw.read_csv(tmp_path / "m.csv")) == len(rows)
