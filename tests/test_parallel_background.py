"""parallel.Background: items run in the kept workers while no pmap uses them (issue 13)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

import isac_mission as im
from isac_mission import parallel
from isac_mission.planning.trajectory import initial, slots


def test_background_results_are_the_map_in_order():
    items = list(range(1, 12))
    b = parallel.Background(math.factorial, items, workers=2)
    assert parallel.pmap(math.sqrt, [4.0, 9.0], workers=2) == [2.0, 3.0]   # a map meanwhile
    assert b.result() == [math.factorial(x) for x in items]


def test_no_background_item_starts_while_a_map_uses_the_pool():
    parallel.pmap(abs, [-1, -2], workers=2)                  # the pool up
    with parallel._foreground():
        b = parallel.Background(math.factorial, range(6), workers=2)
        assert not b._futures                               # held back while the map runs
    assert b._futures                                        # fed once the map is done
    assert b.result() == [math.factorial(x) for x in range(6)]


def test_background_items_start_only_in_the_workers_a_map_leaves_free():
    """A map with one item pending on a 2-worker pool leaves one worker to the background
    (P1's single solves); with two pending, none; as the map's items finish, the rest start."""
    parallel.pmap(abs, [-1, -2], workers=2)                  # the pool up
    slow = [0.4] * 4                      # items that cannot finish while the test looks
    with parallel._foreground(2) as fg:
        b = parallel.Background(time.sleep, slow, workers=2)
        assert not b._futures
        fg.finished_one()                                    # one of the map's items done
        assert len(b._futures) == 1
    assert b.result() == [None] * 4
    with parallel._foreground(1):
        b = parallel.Background(time.sleep, slow, workers=2)
        assert len(b._futures) == 1                          # beside the map's one item
    assert b.result() == [None] * 4


def test_one_worker_runs_nothing_before_result_and_errors_propagate():
    b = parallel.Background(math.factorial, [3, 4], workers=1)
    assert not b._futures
    assert b.result() == [6, 24]
    bad = parallel.Background(math.sqrt, [4.0, -1.0, 9.0], workers=2)
    with pytest.raises(ValueError):
        bad.result()
    c = parallel.Background(math.factorial, range(8), workers=2)
    c.cancel()                                  # no more items start; result() maps the rest
    assert c.result() == [math.factorial(x) for x in range(8)]
    d = parallel.Background(math.factorial, range(8), workers=2)
    done = d.settled()                          # what was started, nothing more after
    assert done and all(v == math.factorial(i) for i, v in done.items())
    assert d.settled() == done


@pytest.fixture(scope="module")
def dyn():
    # quick_px4 with time to reach the hover point: FHF and the straight flight both start
    return im.load_scenario("missions/quick_px4.toml").replace(slots=8, duration_s=24.0)


def test_a_prefetched_round_gives_the_round_it_replaces(dyn):
    """slots.PrefetchedRound + beam_round(solved=): the straight flight's cold problems solved
    in the background give the same round-0 arrays (and problem count) as solving them with
    the other candidate's in one round."""
    q_sf = initial.straight_trajectory(dyn)
    q_other = q_sf.copy()
    q_other[1:-1, 1] += 20.0                     # same endpoints: slots 0 and N-1 shared
    both = np.vstack([q_other, q_sf])
    plain = slots.beam_round(dyn, both, "isac", workers=2)
    pre = slots.PrefetchedRound(dyn, q_sf, "isac", method="fast", workers=2)
    parallel.pmap(abs, [-1, -2], workers=2)         # a map meanwhile: some problems not started
    known = pre.solved()
    assert 0 < len(known) <= len(pre.keys)
    got = slots.beam_round(dyn, both, "isac", workers=2, solved=known)
    for name in ("w", "R", "iterations", "feasible", "sensing_dual"):
        assert np.array_equal(getattr(got, name), getattr(plain, name)), name
    assert got.solved == plain.solved


def test_a_dynamics_aware_plan_is_the_same_with_the_prefetch(dyn):
    """The prefetch runs with more than one worker only; the plan (q, beams, history) is the
    one of a single-process plan, bit for bit."""
    one = im.plan_mobile(dyn, workers=1, max_outer=2, sub_slots=0)
    two = im.plan_mobile(dyn, workers=2, max_outer=2, sub_slots=0)
    assert np.array_equal(one.q, two.q)
    assert np.array_equal(one.w, two.w) and np.array_equal(one.Rs, two.Rs)
    assert one.history == two.history
    assert (one.diagnostics["beam_problems_per_round"]
            == two.diagnostics["beam_problems_per_round"])
    # the straight flight was a candidate, so its prefetched beams were used
    assert "straight" in [c["method"] for c in two.diagnostics["init"]["candidates"]]
