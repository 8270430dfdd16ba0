"""isac-mission: joint UAV maneuver and beamforming design for integrated sensing and
communication (Lyu, Zhu, Xu, "Joint Maneuver and Beamforming Design for UAV-Enabled ISAC"),
emitted as a MAVLink waypoint mission.

Python API::

    import isac_mission as im
    sc = im.load_scenario("missions/paper.toml")
    one = im.solve_beams(sc, (500.0, 450.0))        # beams at one location (N = 1)
    hover = im.plan_hover(sc, design="isac")        # P1
    mobile = im.plan_mobile(sc, design="isac")      # P2
    mobile.save("out/paper")                        # solution.npz + summary.json
    mobile.avg_weighted_sum_rate                    # bps/Hz
"""

from __future__ import annotations

from .errors import InfeasibleProblem, IsacError, LinkError, ScenarioError, SolverFailed
from .planning.placement import plan_hover, solve_beams
from .model.scenario import Scenario, load_scenario, parse_scenario
from .solution import Solution

__version__ = "0.1.0"


def plan_mobile(scenario: Scenario, design: str = "isac", **kwargs) -> Solution:
    """P2: trajectory and beams of a mobile UAV (:func:`.planning.trajectory.plan_mobile`)."""
    from .planning.trajectory import plan_mobile as _plan_mobile

    return _plan_mobile(scenario, design=design, **kwargs)


__all__ = ["InfeasibleProblem", "IsacError", "LinkError", "Scenario", "ScenarioError",
           "Solution", "SolverFailed", "load_scenario", "parse_scenario", "plan_hover",
           "plan_mobile", "solve_beams", "__version__"]
