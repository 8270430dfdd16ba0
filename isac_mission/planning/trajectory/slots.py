"""Per-slot problems of a trajectory: P6 (the beams of every slot, across processes) and the
full-power sensing-only covariances (P9 per slot) that P10 and the sensing rows of P8.l use.

Identical problems (hovering slots with identical warm starts) are solved once; the worker
processes are kept between rounds (:mod:`isac_mission.parallel`). Results do not depend on the
worker count. Within a plan (:func:`beams.sensing.shared_solves`) a slot's sensing SDP that the
plan already solved at its position goes to the worker with the slot, and the ones the workers
solve come back, so that the full-power sensing rows at those positions are not solved again.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np

from ...beams import Method, min_sensing_power, optimize_beams
from ...beams.sensing import known_sensing, remember
from ...errors import InfeasibleProblem, SolverFailed
from ...model.scenario import Scenario
from ...parallel import pmap

#: SCA tolerance of the per-slot beam problems inside Algorithm 1 (every round warm-starts from
#: the last, so the final beams are polished over the rounds anyway).
BEAM_RTOL = 1e-4


#: Dynamics-aware plans: a slot's warm beams that miss its sensing rows (the last round's, a
#: trial step away) start the SCA linearised as they are, not repaired
#: (``optimize_beams(linearise_warm=True)``); kinematic plans never (their floats as before).
LINEARISE_WARM = True


def _slot_beams(item, sc: Scenario, method: Method, design: str):
    """P3 at one slot: (w, R, iterations, status, sensing_dual, the sensing SDP's result or
    None); ``item`` = (q, warm, the SDP's result at q if known or None)."""
    q, warm, sens = item
    try:
        if sens is None and (design == "sensing-only" or (design == "isac" and sc.gamma > 0)):
            sens = min_sensing_power(sc, q, method)     # what optimize_beams would solve
        r = optimize_beams(sc, q, method=method, design=design, warm=warm, rtol=BEAM_RTOL,
                           sensing=sens, linearise_warm=LINEARISE_WARM and
                           sc.max_accel_mps2 is not None)
    except InfeasibleProblem:
        if warm is None:
            raise
        return None, None, 0, "infeasible", None, sens
    except SolverFailed:
        # A trial position on the edge of the feasible set (Gamma_max(q) equal to Gamma to
        # ~1e-12) can defeat the conic solver; the slot keeps its warm beams and counts as not
        # feasible there (a trial slot that is lost), which is what it nearly is.
        if warm is None:
            raise
        return None, None, 0, "solver failed", None, sens
    return r.w, r.R, r.iterations, r.status, r.sensing_dual, sens


@dataclasses.dataclass(frozen=True, eq=False)
class BeamRound:
    """P6 result: beams (N, K, M), (N, M, M); ``feasible`` (N,) False where Gamma_max(q[n]) <
    Gamma (those slots keep their warm-start beams); ``solved`` distinct problems solved;
    ``sensing_dual`` (N, J) the multipliers of the sensing constraints per slot [bps/Hz per W]
    (zeros without sensing; slots not solved keep the third entry of ``warm`` if given)."""

    w: np.ndarray
    R: np.ndarray
    iterations: np.ndarray
    feasible: np.ndarray
    statuses: dict
    solved: int
    seconds: float
    sensing_dual: np.ndarray | None = None


def _key(q: np.ndarray, warm) -> bytes:
    k = np.round(np.asarray(q, dtype=float), 9).tobytes()
    if warm is not None:
        k += np.ascontiguousarray(warm[0]).tobytes() + np.ascontiguousarray(warm[1]).tobytes()
    return k


class PrefetchedRound:
    """The cold P6 problems of a trajectory started in the workers' idle time
    (:class:`parallel.Background`) for a later :func:`beam_round` (``solved=``): a round-0
    candidate known before P1 (the straight flight), solved while this process does P1's
    single solves. The results are :func:`_slot_beams`' own, so the round is the same."""

    def __init__(self, sc: Scenario, q: np.ndarray, design: str, *, method: Method,
                 workers: int | None) -> None:
        from ...parallel import Background
        self.sc, self.method = sc, method
        self.q = np.asarray(q, dtype=float)
        self.keys: list[bytes] = []
        items = []
        for n in range(len(self.q)):
            k = _key(self.q[n], None)
            if k not in self.keys:
                self.keys.append(k)
                items.append((self.q[n], None, known_sensing(sc, self.q[n], method)))
        self._bg = Background(functools.partial(_slot_beams, sc=sc, method=method,
                                                design=design), items, workers=workers)

    def remember_done(self) -> None:
        """The sensing SDPs of the problems solved so far, into this process's shared solves
        (the candidate's feasibility check needs them next)."""
        for r in self._bg.done_results().values():
            if r[5] is not None:
                remember(self.sc, r[5], self.method)

    def solved(self) -> dict[bytes, tuple]:
        """{problem key: _slot_beams result} of the problems started (waits for those running;
        starts no more: the rest are the round's own, solved in its one map)."""
        return {self.keys[i]: r for i, r in self._bg.settled().items()}

    def cancel(self) -> None:
        self._bg.cancel()


def beam_round(sc: Scenario, q: np.ndarray, design: str, *, method: Method = "fast",
               workers: int | None = None, warm: tuple[np.ndarray, np.ndarray] | None = None,
               only: np.ndarray | None = None, description: str = "P6 beams",
               solved: dict[bytes, tuple] | None = None) -> BeamRound:
    """P6 at a trajectory: N per-slot P3 problems, across processes (order-preserving).

    ``warm`` = (w, R) per slot (or (w, R, sensing_dual)) warm-starts every slot from its own
    previous beams; ``only``
    (N,) bool restricts the solves to some slots (the others keep ``warm``). Identical problems
    (same position and warm start, e.g. hovering slots) are solved once; the worker processes
    are kept between rounds (:mod:`parallel`), so each compiles its cvxpy problems once.
    Deterministic: the result does not depend on ``workers``. ``solved``: {problem key:
    result} of problems already solved (:class:`PrefetchedRound`), used as they are and
    counted in ``solved`` as if solved here.
    """
    t0 = time.perf_counter()
    q = np.asarray(q, dtype=float)
    N = q.shape[0]
    todo = np.ones(N, bool) if only is None else np.asarray(only, bool).copy()
    if warm is None and not todo.all():
        raise ValueError("only= needs warm= beams for the slots that are not solved")
    keys: dict[bytes, int] = {}
    items, which = [], np.full(N, -1)
    reused: dict[bytes, tuple] = {}          # problems of ``solved`` this round uses
    given: dict[int, tuple] = {}             # slot -> its result from ``solved``
    for n in np.flatnonzero(todo):
        wm = None if warm is None else (warm[0][n], warm[1][n])
        k = _key(q[n], wm)
        if solved is not None and k in solved:
            reused[k] = given[n] = solved[k]
            continue
        if k not in keys:
            keys[k] = len(items)
            items.append((q[n], wm, known_sensing(sc, q[n], method)))
        which[n] = keys[k]
    fn = functools.partial(_slot_beams, sc=sc, method=method, design=design)
    res = pmap(fn, items, workers=workers, description=description) if items else []
    for r in res + list(reused.values()):   # solved in a worker: known to this process's plan
        if r[5] is not None:
            remember(sc, r[5], method)
    slots = ((n, res[which[n]][:5] if which[n] >= 0 else
              given[n][:5] if n in given else None) for n in range(N))
    return assemble_round(sc, N, warm, slots, solved=len(items) + len(reused), t0=t0)


def assemble_round(sc: Scenario, N: int, warm, slots, *, solved: int, t0: float) -> BeamRound:
    """The BeamRound of ``slots`` = (n, (w, R, iterations, status, sensing_dual) or None), one
    per slot solved (None: not solved, counted "unchanged"); every other slot keeps ``warm`` =
    (w, R[, sensing_dual]) (zeros without). A slot whose w is None (infeasible or failed)
    keeps its warm beams and is marked not feasible."""
    if warm is not None:
        w, R = np.array(warm[0], dtype=complex), np.array(warm[1], dtype=complex)
    else:
        w = np.zeros((N, sc.K, sc.M), complex)
        R = np.zeros((N, sc.M, sc.M), complex)
    its = np.zeros(N, int)
    lam = np.zeros((N, sc.J))
    if warm is not None and len(warm) > 2 and warm[2] is not None:
        lam[:] = warm[2]
    feasible = np.ones(N, bool)
    statuses: dict[str, int] = {}
    for n, r in slots:
        if r is None:
            statuses["unchanged"] = statuses.get("unchanged", 0) + 1
            continue
        wn, Rn, itn, st, dn = r
        statuses[st] = statuses.get(st, 0) + 1
        its[n] = itn
        if wn is None:
            feasible[n] = False
            continue
        w[n], R[n] = wn, Rn
        lam[n] = 0.0 if dn is None else dn
    return BeamRound(w=w, R=R, iterations=its, feasible=feasible, statuses=statuses,
                     solved=solved, seconds=time.perf_counter() - t0, sensing_dual=lam)


class FullPowerSensing:
    """The full-power sensing-only covariance P_max R_unit / tr R_unit (P9) per slot position.

    Used as the P10 per-slot solution and, linearised in (34), as the first-order model of
    q in Q^h in the re-optimised acceptance: Gamma_max(q') >= min_j zeta_full,j(q') / d_j^2(q').
    Positions are cached across calls (the solves are deterministic).
    """

    def __init__(self, sc: Scenario, method: Method) -> None:
        self.sc, self.method = sc, method
        self.cache: dict[bytes, np.ndarray] = {}

    def at(self, p: np.ndarray) -> np.ndarray:
        k = _key(p, None)
        if k not in self.cache:
            self.cache[k] = min_sensing_power(self.sc, p, self.method).full_power(
                self.sc.max_power_w)
        return self.cache[k]

    def __call__(self, q: np.ndarray, only: np.ndarray | None = None,
                 R_old: np.ndarray | None = None) -> np.ndarray:
        """(N, M, M) at every slot, or at the ``only`` slots (the others keep ``R_old``)."""
        q = np.asarray(q, dtype=float)
        R = np.zeros((len(q), self.sc.M, self.sc.M), complex) if R_old is None else R_old.copy()
        todo = np.ones(len(q), bool) if only is None else only
        for n in np.flatnonzero(todo):
            R[n] = self.at(q[n])
        return R


#: :func:`neighbour_walks`: a slot whose neighbour's objective is this much higher (relative)
#: is solved again from the neighbour's beams ...
MODE_JUMP = 0.05
#: ... and the walk goes on to the next slot while each solve beats the slot's own beams by this
#: much (relative; the beam problems' SCA tolerance ten times over).
WALK_GAIN = 1e-3


def _walk(item, sc: Scenario, method: Method, design: str):
    """Slots solved again in order, each from the last improved slot's beams, while that gains:
    ``item`` = (warm beams, [(slot, q, own objective, the SDP's result at q or None), ...]);
    [(slot, (w, R), objective), ...] of the slots improved."""
    from .gradients import slot_objectives
    warm, seq = item
    out = []
    for n, q, own, sens in seq:
        w, R, *_ = _slot_beams((q, warm, sens), sc, method, design)
        if w is None:
            break
        value = float(slot_objectives(sc, q[None], w[None], R[None])[0])
        if value <= own * (1.0 + WALK_GAIN):
            break
        out.append((n, (w, R), value))
        warm = (w, R)
    return out


def neighbour_walks(sc: Scenario, q: np.ndarray, w: np.ndarray, R: np.ndarray, design: str, *,
                    method: Method = "fast",
                    workers: int | None = None) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """P6's beams (w (N, K, M), R (N, M, M)) where a slot is stuck in a worse local optimum
    than its neighbour's.

    The per-slot problem is not convex, the SCA keeps the set of users its start serves, and
    each round warm-starts a slot from its own last beams, so a run of slots whose cold beams
    found a worse optimum keeps it through every round (paper_px4: 8 slots at 24.6 bps/Hz
    between neighbours at 33.7 and 32.6, whose beams, as a warm start, give 32.4 there). Where a
    slot's objective is below its neighbour's by more than :data:`MODE_JUMP`, it is solved again
    from the neighbour's beams, and the walk goes on along that direction while each slot gains
    :data:`WALK_GAIN` (walks across processes). Every slot keeps the best beams found for it.

    Returns (w, R, the slots that changed, ascending); ``w`` and ``R`` themselves when none did.
    """
    from .gradients import slot_objectives
    q = np.asarray(q, dtype=float)
    N = q.shape[0]
    v = slot_objectives(sc, q, w, R)
    walks = []
    for n in range(N):
        for d in (-1, 1):
            m = n + d
            if 0 <= m < N and v[n] > v[m] * (1.0 + MODE_JUMP):
                seq = [(k, q[k], float(v[k]), known_sensing(sc, q[k], method))
                       for k in range(m, N if d > 0 else -1, d)]
                walks.append(((w[n], R[n]), seq))
    if not walks:
        return w, R, []
    parts = pmap(functools.partial(_walk, sc=sc, method=method, design=design), walks,
                 workers=workers, description="P6 beams from a neighbour's")
    best: dict[int, tuple] = {}
    for part in parts:
        for n, beams, value in part:
            if value > best.get(n, (None, -np.inf))[1]:
                best[n] = (beams, value)
    if not best:
        return w, R, []
    w, R = w.copy(), R.copy()
    for n, ((wn, Rn), _) in best.items():
        w[n], R[n] = wn, Rn
    return w, R, sorted(best)
