"""Behaviour is pinned: quick.toml's mobile ISAC plan and P1 optima equal the stored reference.

The reference (``benchmarks/results/reference_numbers.json``) was recorded before the package
was restructured; ``python benchmarks/check_reference.py`` checks paper.toml too.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("check_reference",
                                               ROOT / "benchmarks" / "check_reference.py")
check_reference = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(check_reference)


def test_quick_plans_match_the_recorded_reference():
    ref = json.loads(check_reference.REFERENCE.read_text())["quick.toml"]
    got = check_reference.numbers("quick.toml")
    np.testing.assert_allclose(got["mobile_objective"], ref["mobile_objective"], rtol=1e-9)
    np.testing.assert_allclose(got["hover_objective"], ref["hover_objective"], rtol=1e-9)
    assert got["hover_optima_m"] == ref["hover_optima_m"]
    assert check_reference.compare(ref, got) == []
