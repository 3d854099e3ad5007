"""Multi-target tracking: convergence, identities through crossings and occlusions, track life."""

import numpy as np
import pytest

from twin.contracts import Detections
from twin.perception.tracking import Tracker, TrackerConfig

DT = 0.025


def detections(pos_robot, partial=None, stamp=0.0):
    pos = np.asarray(pos_robot, dtype=float).reshape(-1, 2)
    k = len(pos)
    return Detections(stamp=stamp, pos_robot=pos, radius=np.full(k, 0.3), width=np.full(k, 0.55),
                      num_points=np.full(k, 20), partial=np.zeros(k, bool) if partial is None else partial)


def to_robot(p_world, pose):
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(p_world) - pose[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def run(truth_fn, seconds, *, robot=lambda t: np.array([0.0, 0.0, 0.0]), std=0.02, seed=0, hide=None,
        config=TrackerConfig()):
    """Feed noisy detections of truth_fn(t) -> (N, 2) world positions; return (tracker, per-step (tracks, truth))."""
    rng = np.random.default_rng(seed)
    tracker = Tracker(config)
    log = []
    for k in range(1, round(seconds / DT) + 1):
        t = k * DT
        truth = truth_fn(t)
        pose = robot(t)
        visible = np.ones(len(truth), bool) if hide is None else ~hide(t)
        z = to_robot(truth[visible], pose) + rng.normal(0, std, (int(visible.sum()), 2))
        log.append((tracker.update(detections(z), pose, t), truth))
    return tracker, log


def assigned_ids(tracks, truth, max_dist=0.5):
    """Id of the confirmed track nearest each target (None when farther than max_dist)."""
    out = []
    for p in truth:
        conf = np.flatnonzero(tracks.confirmed)
        if conf.size == 0:
            out.append(None)
            continue
        d = np.linalg.norm(tracks.pos_world[conf] - p, axis=1)
        out.append(int(tracks.ids[conf][np.argmin(d)]) if d.min() < max_dist else None)
    return out


def test_constant_velocity_targets_converge_seen_from_a_moving_robot():
    start = np.array([[2.0, 3.0], [5.0, -2.0], [-3.0, 1.0]])
    vel = np.array([[0.8, -0.3], [-0.5, 0.5], [0.0, 1.0]])
    robot = lambda t: np.array([0.6 * t, 0.1 * t, 0.2 * t])  # noqa: E731 (drives and turns)
    _, log = run(lambda t: start + vel * t, 4.0, robot=robot)
    tracks, truth = log[-1]
    assert tracks.confirmed.sum() == 3 and len(tracks) == 3
    order = [int(np.argmin(np.linalg.norm(tracks.pos_world - p, axis=1))) for p in truth]
    assert np.abs(tracks.pos_world[order] - truth).max() < 0.03
    assert np.abs(tracks.vel_world[order] - vel).max() < 0.08
    # The covariance shrinks from its birth value and stays symmetric positive definite.
    assert np.all(np.linalg.eigvalsh(tracks.cov) > 0)
    assert np.all(tracks.cov[:, 2, 2] < 0.05)


def test_two_crossing_targets_keep_their_identities():
    """Perpendicular paths through one point, B one second behind A: closest approach 0.7 m."""
    lag = 0.7 * np.sqrt(2.0)

    def truth(t):
        return np.array([[t - 3.0, 1.0], [0.0, t - 3.0 - lag + 1.0]])

    for seed in range(5):
        _, log = run(truth, 6.0, seed=seed)
        ids = np.array([assigned_ids(tr, tru) for tr, tru in log[40:]])
        assert ids[0, 0] != ids[0, 1]
        assert np.all(ids == ids[0]), f"identity switch with seed {seed}"


def test_coasting_through_a_short_occlusion_keeps_the_identity():
    start, vel = np.array([[3.0, -1.0]]), np.array([[0.0, 0.8]])
    hide = lambda t: np.array([1.0 <= t < 1.6])  # noqa: E731
    _, log = run(lambda t: start + vel * t, 3.0, hide=hide)
    ids = [assigned_ids(tr, tru)[0] for tr, tru in log[30:]]
    shown = [i for i in ids if i is not None]
    assert len(set(shown)) == 1
    # Reported while coasting up to report_coast_s (0.5 s), then kept but not reported until it is seen again.
    last_seen = 0.975
    for (tracks, _), i in zip(log[30:], ids, strict=True):
        t = tracks.stamp
        hidden_long = 1.0 <= t < 1.6 and t - last_seen > TrackerConfig().report_coast_s + 1e-9
        assert (i is None) == hidden_long, t
    hidden = log[round(1.4 / DT) - 1][0]
    assert hidden.coast_s[0] == pytest.approx(1.4 - last_seen, abs=1e-9)
    assert ids[-1] == shown[0]


def test_birth_confirmation_and_deletion():
    cfg = TrackerConfig(confirm_hits=3, max_coast_s=0.2)
    tracker = Tracker(cfg)
    pose = np.zeros(3)
    for k in range(2):
        tracks = tracker.update(detections([[2.0, 0.0]]), pose, k * DT)
    assert len(tracks) == 1 and not tracks.confirmed[0]
    tracks = tracker.update(detections([[2.0, 0.0]]), pose, 2 * DT)
    assert tracks.confirmed[0]
    # A tentative track dies at its first miss; a confirmed one after max_coast_s.
    tracks = tracker.update(detections([[2.0, 0.0], [-3.0, 1.0]]), pose, 3 * DT)
    assert len(tracks) == 2
    tracks = tracker.update(detections([]), pose, 4 * DT)
    assert len(tracks) == 1 and tracks.confirmed[0]
    t = 4 * DT
    while t < 3 * DT + 0.2 - 1e-9:
        t += DT
        tracks = tracker.update(detections([]), pose, t)
        assert len(tracks) == 1
    tracks = tracker.update(detections([]), pose, t + DT)
    assert len(tracks) == 0
    assert len(tracker.tracks()) == 0


def test_a_place_seen_empty_drops_the_coasting_track(make_scan):
    tracker = Tracker(TrackerConfig(max_coast_s=5.0, max_seen_empty_scans=3))
    pose = np.zeros(3)
    for k in range(5):
        tracker.update(detections([[3.0, 0.0]]), pose, k * DT)
    # The person is gone and the beams at its bearing reach the far wall: gone after 3 scans.
    empty = make_scan([], walls=[((10, -10), (10, 10))])
    alive = [len(tracker.update(detections([]), pose, (5 + k) * DT, empty)) for k in range(4)]
    assert alive == [1, 1, 0, 0]
    # Hidden behind a nearer person instead: the scan cannot disprove it, it keeps coasting.
    tracker.reset()
    for k in range(5):
        tracker.update(detections([[3.0, 0.0]]), pose, k * DT)
    occluder = make_scan([[1.5, 0.0]])
    alive = [len(tracker.update(detections([[1.5, 0.0]]), pose, (5 + k) * DT, occluder)) for k in range(10)]
    assert all(a >= 1 for a in alive)
    assert 0 in tracker.tracks().ids


def test_partial_detections_move_the_track_less():
    pose = np.zeros(3)
    moved = []
    for partial in (False, True):
        tracker = Tracker()
        for k in range(40):
            tracker.update(detections([[3.0, 0.0]]), pose, k * DT)
        tracks = tracker.update(detections([[3.0, 0.08]], partial=np.array([partial])), pose, 40 * DT)
        moved.append(abs(tracks.pos_world[0, 1]))
    assert moved[0] > 0.01 and moved[1] < 0.3 * moved[0]


def test_duplicate_tracks_merge_into_the_older():
    tracker = Tracker(TrackerConfig(merge_dist_m=0.3))
    pose = np.zeros(3)
    for k in range(4):
        tracker.update(detections([[3.0, 0.0]]), pose, k * DT)
    tracks = tracker.update(detections([[3.0, 0.0], [3.0, 0.25]]), pose, 4 * DT)
    assert tracks.ids.tolist() == [0]


def test_bad_settings():
    with pytest.raises(ValueError, match="meas_std_m"):
        TrackerConfig(meas_std_m=0.0)
    with pytest.raises(ValueError, match="confirm_hits"):
        TrackerConfig(confirm_hits=0)


def test_a_person_hidden_longer_than_the_coast_gets_its_id_back_nearby():
    start, vel = np.array([[3.0, 0.0]]), np.array([[0.0, 0.2]])
    hide = lambda t: np.array([1.0 <= t < 3.6])  # noqa: E731 (longer than max_coast_s = 2 s)
    ids = {}
    for window in (0.0, 3.0):
        _, log = run(lambda t: start + vel * t, 5.0, hide=hide, config=TrackerConfig(relink_window_s=window))
        before = assigned_ids(log[round(0.9 / DT)][0], log[round(0.9 / DT)][1])[0]
        after = assigned_ids(log[-1][0], log[-1][1])[0]
        ids[window] = (before, after)
    assert ids[0.0][0] != ids[0.0][1]  # without re-identification: a new track
    assert ids[3.0][0] == ids[3.0][1]


def scan_and_detect(centres, stamp):
    from tests.perception.conftest import circle_scan
    from twin.perception.detection import detect

    scan = circle_scan(centres, std=0.01, seed=int(stamp * 1000), stamp=stamp)
    return scan, detect(scan)


def test_a_person_hidden_behind_another_for_4_s_keeps_its_id():
    """Detections from synthetic scans: a static person at 1 m hides one walking at 0.6 m/s 5 m away for over 4 s;
    the scan cannot disprove the hidden track, and where its last state predicts it (not where it was lost,
    1.3 m short of where it reappears) gives the id back."""
    occluder = np.array([1.0, 0.0])
    tracker = Tracker()
    pose = np.zeros(3)
    ids_seen, unseen, longest_gap = [], 0.0, 0.0
    for k in range(1, round(10.0 / DT) + 1):
        t = k * DT
        walker = np.array([5.0, -3.0 + 0.6 * t])
        scan, dets = scan_and_detect([occluder, walker], t)
        tracks = tracker.update(dets, pose, t, scan)
        conf = np.flatnonzero(tracks.confirmed)
        d = np.linalg.norm(tracks.pos_world[conf] - walker, axis=1) if conf.size else np.zeros(0)
        if d.size and d.min() < 0.5:
            ids_seen.append(int(tracks.ids[conf][np.argmin(d)]))
        walker_detected = bool(np.any(np.linalg.norm(dets.pos_robot - walker, axis=1) < 0.3))
        unseen = unseen + DT if not walker_detected else 0.0
        longest_gap = max(longest_gap, unseen)
    assert longest_gap > 4.0  # it really was hidden for longer than max_coast_s
    assert len(ids_seen) > 200 and len(set(ids_seen)) == 1


def test_a_coasting_track_does_not_merge_away_a_seen_neighbour():
    """Track A's person vanishes; its constant-velocity guess drifts onto B, who is seen: B keeps its id."""
    tracker = Tracker(TrackerConfig(max_coast_s=3.0))
    pose = np.zeros(3)
    for k in range(40):  # A walks toward B's place at 1 m/s, B stands still
        t = k * DT
        tracks = tracker.update(detections([[3.0, -1.0 + t], [3.0, 0.5]]), pose, t)
    ids = {tuple(np.round(p, 1)): int(i) for p, i in zip(tracks.pos_world, tracks.ids, strict=True)}
    b_id = ids[(3.0, 0.5)]
    for k in range(40, 80):  # A is gone; its guess passes over B
        tracks = tracker.update(detections([[3.0, 0.5]]), pose, k * DT)
        near_b = np.linalg.norm(tracks.pos_world - [3.0, 0.5], axis=1) < 0.1
        assert b_id in tracks.ids[near_b].tolist()


def test_a_hidden_person_stays_reported_longer_than_one_in_free_view(make_scan):
    """Both tracks lose their detections at once. Behind a nearer person the track is reported for
    report_occluded_s; in free view (no scan to tell), for report_coast_s; both stay alive meanwhile."""
    cfg = TrackerConfig(report_coast_s=0.5, report_occluded_s=1.0, max_coast_s=2.0)
    pose = np.zeros(3)
    reported = {}
    for case in ("occluded", "no scan"):
        tracker = Tracker(cfg)
        for k in range(10):
            tracker.update(detections([[4.0, 0.0]]), pose, k * DT)
        shown = []
        for k in range(10, 10 + round(1.5 / DT)):
            scan = make_scan([[2.0, 0.0]]) if case == "occluded" else None
            dets = detections([[2.0, 0.0]]) if case == "occluded" else detections([])
            tracks = tracker.update(dets, pose, k * DT, scan)
            shown.append(bool(np.any(np.linalg.norm(tracks.pos_world - [4.0, 0.0], axis=1) < 0.1)))
        assert any(int(i) == 0 for i in tracker._ids)  # still alive inside the tracker
        reported[case] = sum(shown) * DT
    assert reported["occluded"] == pytest.approx(1.0, abs=DT + 1e-9)
    assert reported["no scan"] == pytest.approx(0.5, abs=DT + 1e-9)


REID = TrackerConfig()  # delayed joint re-identification (the default)
GREEDY = TrackerConfig(reid_delay_s=0.0)  # the greedy relinking of lost tracks only


def test_a_person_who_slows_while_hidden_gets_the_id_of_its_coasting_track_back():
    """Hidden for 1.5 s behind someone, the person slows from 1.0 to 0.6 m/s: it reappears 0.6 m short of its
    track's constant-velocity guess, outside the 0.4 m gate, while that track still coasts (alive, unreported).
    Greedy re-identification only looks at lost tracks and gives a new id; the delayed joint one, once the new
    track's velocity is known, gives the coasting track's id back."""

    def truth(t):
        if t < 1.0:
            return np.array([[3.0 + 1.0 * t, -2.0]])
        if t < 2.5:
            return np.array([[4.0 + 0.6 * (t - 1.0), -2.0]])
        return np.array([[4.9 + 0.6 * (t - 2.5), -2.0]])

    hide = lambda t: np.array([1.0 <= t < 2.5])  # noqa: E731
    out = {}
    for name, cfg in (("greedy", GREEDY), ("joint", REID)):
        ids = []
        for seed in range(5):
            _, log = run(truth, 4.0, hide=hide, seed=seed, config=cfg)
            before = assigned_ids(*log[round(0.95 / DT)])[0]
            after = assigned_ids(*log[-1])[0]
            ids.append((before, after))
        out[name] = ids
    assert all(b is not None and a is not None and b != a for b, a in out["greedy"])
    assert all(b is not None and b == a for b, a in out["joint"])


def test_joint_reidentification_uses_velocity_where_position_misleads():
    """Two people walking toward each other on lanes 0.4 m apart are hidden together for 1.4 s, in which they
    stand still for 1.2 s (a jam); their tracks die after 1 s of coasting. Each reappears 0.5 m from where the
    *other* track's constant-velocity guess is, and 1.2 m from its own: greedy relinking by position swaps the
    two ids; the joint assignment on position and velocity gives each its own id back."""
    va, vb = np.array([1.0, 0.0]), np.array([-1.0, 0.0])

    def truth(t):
        tm = min(t, 1.0) + max(0.0, t - 2.2)  # walking until 1 s, standing 1.0-2.2 s, walking again
        return np.array([[2.0, -2.3] + va * tm, [6.0, -1.9] + vb * tm])

    hide = lambda t: np.array([1.0 <= t < 2.4] * 2)  # noqa: E731
    for name, cfg in (("greedy", GREEDY), ("joint", REID)):
        for seed in range(5):
            _, log = run(truth, 3.6, hide=hide, seed=seed, config=replace_cfg(cfg, max_coast_s=1.0))
            before = assigned_ids(*log[round(0.95 / DT)])
            after = assigned_ids(*log[-1])
            assert None not in before and None not in after
            assert (before == after) == (name == "joint"), (name, seed, before, after)


def replace_cfg(cfg, **kw):
    from dataclasses import replace

    return replace(cfg, **kw)


def test_reidentification_settings_are_checked():
    with pytest.raises(ValueError, match="reid_delay_s"):
        TrackerConfig(reid_delay_s=-1.0)
    with pytest.raises(ValueError, match="reid_chi2"):
        TrackerConfig(reid_chi2=0.0)
