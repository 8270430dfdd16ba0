"""Beams at one UAV location (P3 and its benchmarks).

location.py  the per-location problem: scaled data, results, repair, starting point
sensing.py   sensing-only: minimum power for unit thresholds (FP4 / P9), Gamma_max(q)
fast.py      the fast method (real Gram cones of beampattern polynomials)
sdr.py       the paper's SCA + SDR with Prop. 1
sca.py       optimize_beams: one SCA driver for both methods (fallback fast -> sdr)
"""

from .fast import FACTOR_RTOL, GramProgram
from .location import (BEAM_DESIGNS, METHODS, BeamResult, Design, LocationData, Method,
                       location_data, scaled_objective)
from .sca import SCA_MAX_ITER, SCA_RTOL, BeamMethod, optimize_beams
from .sdr import rank_one_reconstruction
from .sensing import SensingResult, infeasible_here, min_sensing_power
