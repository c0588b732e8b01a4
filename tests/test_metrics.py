"""Metrics against hand-computed trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from flightsim.episode import Trajectory
from flightsim.metrics import ohp, proximity, run_metrics, uav_metrics


def _square() -> Trajectory:
    # 0 -> (3,0) -> (3,4) at one sample per second; checkpoint (3,0) reached at t=3, goal (3,4) at t=7
    pos = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [3, 1], [3, 2], [3, 3], [3, 4]], dtype=float)
    t = np.arange(8, dtype=float)
    seg = np.array([0, 0, 0, 1, 1, 1, 1, 1])
    rays = np.array([[2.0, 4.0]] * 3 + [[1.0, 1.0]] * 5)
    return Trajectory(
        time_s=t,
        pos_m=pos,
        goal_m=np.array([3.0, 4.0]),
        segment=seg,
        outcome="done",
        ray_dist_m=rays,
        reached_time_s=(3.0, 7.0),
        reference_length_m=5.0,
    )


def test_hand_computed_square() -> None:
    m = uav_metrics(_square())
    assert m.tdc_m == pytest.approx(7.0)
    assert m.dtg_m == pytest.approx(0.0)
    assert m.av_m_s == pytest.approx(1.0)
    assert m.completion_time_s == pytest.approx(7.0) and m.completion_mark == "7.00"
    assert m.checkpoint_times_s == (3.0, 4.0)
    assert m.checkpoint_distances_m == pytest.approx((3.0, 4.0))
    # segment 0: mean(1/2, 1/4) = 0.375 each step; segment 1: 1.0; course = mean(0.375, 1.0)
    assert m.ohp_segments == pytest.approx((0.375, 1.0))
    assert m.ohp == pytest.approx(0.6875)
    assert m.path_over_reference == pytest.approx(7.0 / 5.0)
    assert m.steps == 7


def test_ohp_is_a_mean_of_segment_means_not_of_steps() -> None:
    d = np.array([[1.0], [1.0], [1.0], [4.0]])
    seg = np.array([0, 0, 0, 1])
    course, segs = ohp(d, seg)
    assert segs == pytest.approx((1.0, 0.25))
    assert course == pytest.approx(0.625)  # a step mean would give 0.8125
    assert proximity(np.array([[0.0, 2.0]]))[0] == pytest.approx((1e3 + 0.5) / 2)


def test_crashed_and_stuck_marks_and_means() -> None:
    a = _square()
    crashed = Trajectory(
        time_s=np.array([0.0, 1.0, 2.0]),
        pos_m=np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]]),
        goal_m=np.array([0.0, 6.0]),
        segment=np.zeros(3, dtype=np.int64),
        outcome="crashed",
        collisions=1,
    )
    stuck = Trajectory(
        time_s=np.array([0.0, 10.0]),
        pos_m=np.array([[0.0, 0.0], [0.0, 0.0]]),
        goal_m=np.array([3.0, 4.0]),
        segment=np.zeros(2, dtype=np.int64),
        outcome="stuck",
    )
    r = run_metrics([a, crashed, stuck])
    assert [u.completion_mark for u in r.uavs] == ["7.00", "X", "∞"]
    assert r.completed == 1 and r.crashed == 1
    assert r.collision_rate == pytest.approx(1 / 3)
    assert r.mean["dtg_m"] == pytest.approx((0.0 + 4.0 + 5.0) / 3)
    assert r.mean["tdc_m"] == pytest.approx((7.0 + 2.0 + 0.0) / 3)
    assert r.mean["completion_time_s"] == pytest.approx(7.0)  # only UAVs that completed
    assert r.mean["ohp"] == pytest.approx(0.6875)  # only UAVs with rays
