"""Mobile UAV (P2, P10 and the SF / FHF benchmarks): see :mod:`.planner` for the algorithm.

gradients.py     per-slot values and position gradients (eqs 23-37)
subproblems.py   the convex trajectory steps P8.l / P10 (vehicle limits compile themselves in)
trust_region.py  the inner trust-region loop and the two outer loops shared by P2 and P10
initial.py       initial and benchmark trajectories, the choice among P1's hover optima
slots.py         per-slot problems: P6 beams across processes, full-power P9 covariances
planner.py       plan_mobile: the designs put together
"""

from .gradients import (normalised_gains_and_grad, slot_gains_and_grad, slot_min_normalised_gain,
                        slot_objective_and_grad, slot_objectives, slot_rates_and_grad,
                        slot_sensing_ok)
from .initial import (choose_hover_point, fly_hover_fly_trajectory, initial_trajectory,
                      straight_trajectory)
from .planner import ACCEPTANCE, MOBILE_DESIGNS, plan_mobile
from .slots import BEAM_RTOL, BeamRound, FullPowerSensing, beam_round
from .subproblems import p8_trial, p10_trial
from .trust_region import (MAX_INNER, MAX_OUTER, OUTER_RTOL, TR_INIT_FRAC, TR_MIN_FRAC,
                           TrajectoryStep, sensing_trajectory_step, trajectory_step)
