"""Perception metrics: the definitions on hand-made frames."""

import numpy as np
import pytest

from twin.contracts import Tracks
from twin.perception.metrics import MetricsConfig, PerceptionMetrics, visible_fraction


def tracks_of(ids, pos, vel=None, age=2.0, confirmed=True):
    pos = np.asarray(pos, float).reshape(-1, 2)
    k = len(pos)
    vel = np.zeros((k, 2)) if vel is None else np.asarray(vel, float).reshape(-1, 2)
    return Tracks(stamp=0.0, ids=np.asarray(ids, np.int64), pos_world=pos, vel_world=vel,
                  cov=np.tile(np.eye(4), (k, 1, 1)), confirmed=np.full(k, confirmed), age_s=np.full(k, age),
                  coast_s=np.zeros(k))


def add(acc, det, gt, vis, tracks, gt_vel=None):
    gt = np.asarray(gt, float)
    acc.add(dt_s=0.1, det_pos_robot=np.asarray(det, float).reshape(-1, 2), gt_pos_robot=gt,
            visible_fraction=np.asarray(vis, float), tracks=tracks, gt_pos_world=gt,
            gt_vel_world=np.zeros_like(gt) if gt_vel is None else np.asarray(gt_vel, float),
            robot_pos_world=np.zeros(2))


def test_perfect_perception_scores_perfectly():
    acc = PerceptionMetrics()
    gt = [[1.0, 0.0], [3.0, 2.0]]
    for _ in range(10):
        add(acc, gt, gt, [1.0, 1.0], tracks_of([0, 1], gt))
    s = acc.summary()
    assert (s["recall"], s["precision"], s["recall_all"], s["mota"]) == (1.0, 1.0, 1.0, 1.0)
    assert s["position_rmse_m"] == 0.0 and s["velocity_rmse_m_s"] == 0.0
    assert s["id_switches_per_100_track_s"] == 0.0 and s["track_seconds"] == pytest.approx(2.0)


def test_recall_counts_only_near_half_visible_pedestrians():
    acc = PerceptionMetrics(MetricsConfig(near_m=8.0, min_visible_fraction=0.5))
    gt = [[1.0, 0.0], [2.0, 0.0], [9.0, 0.0], [3.0, 3.0]]
    # Detected: the first (visible), the second (hidden: not in recall); missed: the far and the fourth.
    add(acc, [[1.1, 0.0], [2.0, 0.1], [5.0, 5.0]], gt, [1.0, 0.2, 1.0, 0.6], tracks_of([], np.zeros((0, 2))))
    s = acc.summary()
    assert s["recall"] == pytest.approx(1 / 2)  # eligible: first and fourth
    assert s["recall_all"] == pytest.approx(2 / 4)
    assert s["precision"] == pytest.approx(2 / 3)  # all three detections are within 8 m


def test_match_distance_is_0_3_m():
    acc = PerceptionMetrics()
    add(acc, [[1.31, 0.0]], [[1.0, 0.0]], [1.0], tracks_of([], np.zeros((0, 2))))
    add(acc, [[1.29, 0.0]], [[1.0, 0.0]], [1.0], tracks_of([], np.zeros((0, 2))))
    assert acc.summary()["recall"] == pytest.approx(0.5)


def test_identity_switch_rmse_and_mota():
    acc = PerceptionMetrics()
    gt = [[1.0, 0.0], [4.0, 0.0]]
    add(acc, gt, gt, [1, 1], tracks_of([0, 1], [[1.1, 0.0], [4.0, 0.0]], vel=[[0.2, 0.0], [0.0, 0.0]]))
    # Track 1 now sits on pedestrian 0 and track 7 on pedestrian 1: two switches; plus a false track.
    add(acc, gt, gt, [1, 1], tracks_of([1, 7, 9], [[1.0, 0.0], [4.0, 0.0], [6.0, 0.0]]))
    s = acc.summary()
    assert s["counts"]["id_switches"] == 2
    assert s["id_switches_per_100_track_s"] == pytest.approx(100 * 2 / 0.5)
    assert s["counts"]["fp"] == 1 and s["counts"]["fn"] == 0
    assert s["mota"] == pytest.approx(1 - (0 + 1 + 2) / 4)
    assert s["position_rmse_m"] == pytest.approx(np.sqrt(0.01 / 4))
    assert s["velocity_rmse_m_s"] == pytest.approx(np.sqrt(0.04 / 4))


def test_young_tracks_do_not_count_for_velocity():
    acc = PerceptionMetrics()
    add(acc, [[1.0, 0.0]], [[1.0, 0.0]], [1.0], tracks_of([0], [[1.0, 0.0]], vel=[[1.0, 0.0]], age=0.5))
    assert np.isnan(acc.summary()["velocity_rmse_m_s"])


def test_combine_sums_episodes():
    a, b = PerceptionMetrics(), PerceptionMetrics()
    add(a, [[1.0, 0.0]], [[1.0, 0.0]], [1.0], tracks_of([0], [[1.0, 0.0]]))
    add(b, [], [[1.0, 0.0]], [1.0], tracks_of([], np.zeros((0, 2))))
    assert PerceptionMetrics.combine([a, b]).summary()["recall"] == pytest.approx(0.5)


def test_visible_fraction_from_beam_hits():
    inc = np.radians(0.25)
    n = 1081
    true_geom = np.full(n, -1)
    # Pedestrian geom 7 at 3 m dead ahead spans 2 asin(0.1) / inc beams; hide its left half behind geom 8.
    half = np.arcsin(0.3 / 3.0)
    centre = (n - 1) // 2
    span = int(half / inc)
    true_geom[centre - span:centre + span + 1] = 7
    true_geom[centre:centre + span + 1] = 8
    frac = visible_fraction(true_geom, inc, np.array([7, 8]), np.array([[3.0, 0.0], [2.0, 0.5]]), 0.3)
    assert frac[0] == pytest.approx(0.5, abs=0.03)


def test_a_ghost_passing_close_does_not_steal_a_kept_correspondence():
    """CLEAR-MOT keeps last scan's pair while it is within the threshold, even when another track is nearer."""
    acc = PerceptionMetrics()
    gt = [[1.0, 0.0]]
    add(acc, gt, gt, [1.0], tracks_of([0], [[1.3, 0.0]]))
    add(acc, gt, gt, [1.0], tracks_of([0, 5], [[1.3, 0.0], [1.05, 0.0]]))  # track 5 is nearer, 0 still valid
    s = acc.summary()
    assert s["counts"]["id_switches"] == 0 and s["counts"]["fp"] == 1
    add(acc, gt, gt, [1.0], tracks_of([5], [[1.05, 0.0]]))  # track 0 gone: now 5 takes over, one switch
    assert acc.summary()["counts"]["id_switches"] == 1


def test_match_without_conflicts_skips_the_hungarian_call_and_agrees_with_it():
    from scipy.optimize import linear_sum_assignment

    from twin.perception.metrics import _match

    rng = np.random.default_rng(0)
    for trial in range(300):
        n, m = rng.integers(0, 12, size=2)
        a, b = rng.uniform(0, 3 + trial % 5, (n, 2)), rng.uniform(0, 3 + trial % 5, (m, 2))
        r, c = _match(a, b, 0.5)
        if n == 0 or m == 0:
            assert len(r) == len(c) == 0
            continue
        d = np.hypot(*(a[:, None, :] - b[None, :, :]).transpose(2, 0, 1))
        rr, cc = linear_sum_assignment(np.where(d <= 0.5, d, 1e6))
        keep = d[rr, cc] <= 0.5
        np.testing.assert_array_equal(r, rr[keep])
        np.testing.assert_array_equal(c, cc[keep])
