"""Beams at one UAV location (P3 and its benchmarks).

location.py  the per-location problem: scaled data, results, repair, starting point
sensing.py   sensing-only: minimum power for unit thresholds (FP4 / P9), Gamma_max(q)
fast.py      the fast method (real Gram cones of beampattern polynomials)
sdr.py       the paper's SCA + SDR with Prop. 1
columns.py   the columns method (large arrays): each SCA step by column generation over rank-one atoms
sca.py       optimize_beams: one SCA driver for every method (fallback fast -> sdr)
"""

from .columns import ColumnsMethod
from .fast import FACTOR_RTOL, GramProgram
from .location import (AUTO_COLUMNS_FROM_M, BEAM_DESIGNS, METHODS, BeamResult, Design,
                       LocationData, Method, location_data, resolve_method, scaled_objective)
from .sca import SCA_MAX_ITER, SCA_RTOL, BeamMethod, optimize_beams
from .sdr import rank_one_reconstruction
from .sensing import SensingResult, infeasible_here, min_power_for_gains, min_sensing_power
