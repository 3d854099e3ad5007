"""The closed loop: rates, kinematic reproduction, latency and deadline misses, determinism."""

from __future__ import annotations

import math
from dataclasses import asdict, replace

import numpy as np
import pytest

from twin.crowd.kinematic import KinematicWorld, WorldConfig
from twin.crowd.scenarios import ScenarioConfig
from twin.latency import LatencyModel, jetson_agx_orin
from twin.loop import LoopConfig, make_world, run_episode, validate
from twin.noise import EpisodeNoise


@pytest.fixture(scope="module")
def teacher():
    import torch

    from policies.base import make_policy

    torch.set_num_threads(1)
    return make_policy("teacher_qsm", nfe=10, sampler="ddim")


def test_rates_that_do_not_divide_are_refused():
    LoopConfig(wheels="rollers")  # 2.5 ms physics, 40 Hz perception, 4 Hz policy: all divide
    with pytest.raises(ValueError, match="perception period .* not an integer multiple of the physics step"):
        LoopConfig(wheels="rollers", perception_rate_hz=30.0)  # 33.3 ms is not a multiple of 2.5 ms
    with pytest.raises(ValueError, match="policy period .* not an integer multiple of the perception period"):
        LoopConfig(wheels="fast", perception_rate_hz=1 / 0.03)  # 30 ms does not divide 250 ms
    with pytest.raises(ValueError, match="policy period .* not an integer multiple of the physics step"):
        LoopConfig(wheels="fast", policy_rate_hz=3.0, perception_rate_hz=200.0)
    with pytest.raises(ValueError, match="crowd step"):
        LoopConfig(wheels="fast", physics_dt_s=0.003, perception_rate_hz=1 / 0.03, policy_rate_hz=1 / 0.3)
    with pytest.raises(ValueError, match="rules.time_step_s"):
        LoopConfig(wheels="fast", policy_rate_hz=8.0)  # the rules score 0.25 s steps
    with pytest.raises(ValueError, match="perception_rate_hz must be a positive"):
        LoopConfig(perception_rate_hz=0.0)
    cfg = LoopConfig(wheels="fast")
    assert (cfg.ticks_per_perception, cfg.perception_per_policy) == (5, 10)
    assert cfg.rates()["wheel_controller_hz"] == cfg.rates()["physics_hz"] == pytest.approx(200.0)


def _kinematic_record(policy, scenario: ScenarioConfig, visible: bool, seed: int, episode: int):
    world = KinematicWorld(WorldConfig(scenario=scenario, visibility="visible" if visible else "invisible",
                                       autoreset=False))
    obs = world.reset(seed=seed, episode_ids=[episode])
    step, record = 0, None
    while not world.all_done:
        obs, _, _, _, info = world.step(policy.act(obs, generator=EpisodeNoise(seed, [episode], step)))
        step += 1
        record = info["episodes"][0] if info["episodes"] else record
    return record


def test_zero_latency_ground_truth_fast_wheels_reproduce_the_kinematic_world(teacher):
    """Same scenes, same per-step noise: the outcome is the kinematic world's in every episode; time to goal
    within 0.5 s (two policy steps), return within 0.05 and minimum distance within 0.1 m. The twin's rover
    accelerates through wheel torque limits instead of jumping to the commanded velocity, which is what
    these tolerances allow for."""
    scenario = ScenarioConfig(num_humans=5)
    cfg = LoopConfig(wheels="fast", scenario=scenario, latency=LatencyModel(profile="zero"))
    world = make_world(cfg)
    for episode in range(4):
        kin = _kinematic_record(teacher, scenario, True, 0, episode)
        twin = run_episode(world, teacher, cfg, seed=0, episode=episode)
        assert (twin.success, twin.collision, twin.timeout) == (kin.success, kin.collision, kin.timeout), episode
        if kin.success:
            assert abs(twin.time_to_goal_s - kin.time_to_goal_s) <= 0.5 + 1e-9, episode
        assert abs(twin.discounted_return - kin.discounted_return) <= 0.05, episode
        assert abs(twin.min_distance_m - kin.min_distance_m) <= 0.1, episode
        assert twin.deadline_misses == 0 and twin.skipped_policy_steps == 0
        assert twin.physics_failure == ""


class _StepPolicy:
    """Drives along +y at a speed that encodes the policy step: 0.1 * (call + 1) m/s."""

    name = "step_policy"
    nfe = 0

    def __init__(self) -> None:
        self.calls = 0

    def act(self, state, *, generator=None, noise=None):
        self.calls += 1
        return np.array([[0.0, 0.1 * self.calls]])


class _Frames:
    def __init__(self) -> None:
        self.frames, self.started, self.ended = [], 0, None

    def on_episode_start(self, start) -> None:
        self.started += 1

    def on_frame(self, frame) -> None:
        self.frames.append(frame)

    def on_episode_end(self, record) -> None:
        self.ended = record


def test_a_late_action_is_a_deadline_miss_and_the_previous_command_is_held():
    cfg = LoopConfig(wheels="fast", scenario=ScenarioConfig(num_humans=0),
                     latency=LatencyModel(profile="fixed", fixed_s=0.3),
                     rules=replace(LoopConfig().rules, time_limit_s=4.0, timeout_margin_s=0.0))
    obs = _Frames()
    policy = _StepPolicy()
    rec = run_episode(make_world(cfg), policy, cfg, seed=0, episode=0, observers=[obs])
    assert obs.started == 1 and obs.ended == rec
    # Steps start at 0, 0.25, ..., 4.0; the one starting at 4.0 times out (and, as in CrowdNav, still runs).
    assert rec.timeout and rec.steps == 17
    # The computer is busy 0.3 s per action: actions start at t = 0, 0.5, 1.0, ... (every other step).
    assert policy.calls == 9 and rec.deadline_misses == 9 and rec.skipped_policy_steps == 8
    assert rec.latencies_s == (0.3,) * 9
    for f in obs.frames:
        # The command in force at the end of a tick: the latest action whose 0.3 s have passed, else none.
        started = [t for t in np.arange(0.0, 4.5, 0.5) if t + 0.3 <= f.time_s + 1e-9]
        want = 0.1 * len(started)
        assert f.command_vel_world[1] == pytest.approx(want), f.time_s
        assert f.deadline_miss == (f.latency_s is not None)
    issued = [f.time_s for f in obs.frames if f.action_issued]
    assert issued == pytest.approx([0.025 + 0.5 * i for i in range(9)])  # the first tick after each start
    # The rover executes the held command: its y speed follows the commanded one with the wheel lag.
    last = obs.frames[-1]
    assert last.achieved_vel_world[1] == pytest.approx(last.command_vel_world[1], abs=0.05)
    ends = [f for f in obs.frames if f.policy_step_end]
    assert len(ends) == 17 and ends[-1].outcome == "timeout" and all(f.reward == 0.0 for f in ends)


def test_a_validation_run_is_deterministic_for_a_seed(teacher):
    cfg = LoopConfig(wheels="fast", scenario=ScenarioConfig(num_humans=3),
                     latency=LatencyModel(profile="jetson-agx-orin"))
    runs = [validate(teacher, cfg, episodes=2, seed=5, progress=False) for _ in range(2)]
    a, b = ([asdict(r) for r in run.records] for run in runs)
    assert len(a) == len(b) == 2
    assert a == b
    assert runs[0].summary == runs[1].summary
    # The Jetson draws are keyed per (seed, episode, step): a 10-evaluation action takes ~28 ms there.
    lat = [x for r in runs[0].records for x in r.latencies_s]
    assert 0.02 < float(np.mean(lat)) < 0.04
    other = validate(teacher, cfg, episodes=1, seed=6, progress=False).records[0]
    assert other.latencies_s != runs[0].records[0].latencies_s


def test_jetson_profile_reproduces_the_papers_figures():
    """Mean at nfe 100 and the 99.9th percentiles at nfe 100 and 4 are the paper's; the nfe-4 mean rounds to it."""
    prof = jetson_agx_orin()
    assert prof.mean_s(100) == pytest.approx(0.28, abs=1e-9)
    assert prof.quantile_s(100, 0.999) == pytest.approx(0.41, abs=1e-6)
    assert prof.quantile_s(4, 0.999) == pytest.approx(0.026, abs=1e-6)
    assert round(prof.mean_s(4), 3) == 0.011
    model = LatencyModel(profile="jetson-agx-orin")
    draws = np.array([model.draw(100, 0.0, 0, 0, k) for k in range(20000)])
    assert draws.mean() == pytest.approx(0.28, rel=0.01)
    assert np.quantile(draws, 0.999) == pytest.approx(0.41, rel=0.03)
    assert (draws > 0.25).mean() > 0.5  # the 100-step teacher misses most 0.25 s deadlines
    assert model.draw(100, 0.0, 0, 3, 7) == model.draw(100, 99.0, 0, 3, 7)  # measured time ignored, keyed draw
    assert LatencyModel(profile="zero").draw(100, 5.0, 0, 0, 0) == 0.0
    assert LatencyModel(profile="live").draw(100, 0.123, 0, 0, 0) == 0.123
    with pytest.raises(ValueError, match="profile must be one of"):
        LatencyModel(profile="raspberry-pi")
    assert LatencyModel.parse("fixed:0.3") == LatencyModel(profile="fixed", fixed_s=0.3)
    assert math.isclose(LatencyModel.parse("fixed:0.3").draw(0, 0.0, 0, 0, 0), 0.3)


def test_lidar_perception_feeds_the_policy_what_the_tracker_sees():
    """With LiDAR perception the NavState holds the confirmed tracks (not ground truth), frames carry the
    scan, detections and tracks, and the episode reports perception metrics that the summary pools."""
    from policies.baselines import OrcaPolicy
    from twin.loop import summarize_twin

    cfg = LoopConfig(wheels="fast", scenario=ScenarioConfig(num_humans=3), perception="lidar",
                     rules=replace(LoopConfig().rules, time_limit_s=3.0, timeout_margin_s=0.0))
    obs = _Frames()
    rec = run_episode(make_world(cfg), OrcaPolicy(), cfg, seed=0, episode=1, observers=[obs])
    first, later = obs.frames[0], obs.frames[-1]
    assert first.scan is not None and len(first.scan.ranges) == 1081
    assert later.detections is not None and later.tracks is not None
    # The warm-up scans of the standing start scene confirm the tracks before the first action (t = 0).
    issued = [f for f in obs.frames if f.action_issued]
    assert issued[0].navstate.human_mask.sum() == 3
    assert issued[-1].navstate.human_mask.sum() == int(later.tracks.confirmed.sum()) > 0
    pm = rec.perception_metrics
    assert pm["recall"] > 0.9 and pm["precision"] > 0.9 and pm["counts"]["eligible"] > 0
    summary = summarize_twin([rec], cfg.policy_period_s)
    assert summary["perception_pooled"]["recall"] == pytest.approx(pm["recall"])
    # Without the warm-up a track needs 3 scans to be confirmed: the first action sees nobody.
    cold = replace(cfg, perception_warmup_s=0.0)
    obs = _Frames()
    run_episode(make_world(cold), OrcaPolicy(), cold, seed=0, episode=1, observers=[obs])
    assert [f for f in obs.frames if f.action_issued][0].navstate.human_mask.sum() == 0
