"""policies.training building blocks: metrics logs, the run folder's save/resume, selection, the crowd mix."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from policies.training.evaluation import BestOf, Every, selection_score
from policies.training.metrics import MetricsLog
from policies.training.run import ResumeError, RunFolder
from policies.training.worlds import CrowdCell, WorldMix, parse_cells


def test_metrics_log_grows_columns_drops_a_torn_line_and_truncates(tmp_path):
    log = MetricsLog(tmp_path / "m.csv")
    log.append({"minutes": 0.1, "updates": 0})
    log.append({"minutes": 0.2, "updates": 5, "loss": 1.5})
    assert log.header() == ["minutes", "updates", "loss"]
    assert [r["loss"] for r in log.rows()] == ["", "1.5"]
    with open(tmp_path / "m.csv", "a") as f:
        f.write("0.3,9,1.")  # killed mid-write
    assert len(log) == 2
    log.append({"minutes": 0.4, "updates": 12, "loss": 1.0})  # appending after a torn line keeps rows whole
    assert [r["updates"] for r in log.rows()][-1] == "12"
    assert log.truncate(1) == 2
    assert [r["updates"] for r in log.rows()] == ["0"]


def _state(seed: int) -> dict:
    g = torch.Generator().manual_seed(seed)
    net = torch.nn.Linear(3, 2)
    return {"net": net.state_dict(), "gen": g.get_state(), "nested": [torch.arange(3), {"x": 1.5}]}


def test_run_folder_saves_and_resumes_state_clock_logs_and_files(tmp_path):
    run = RunFolder(tmp_path / "run", command="python x.py", fingerprint={"net": [3, 2]}, tensorboard=False)
    log = run.log("metrics")
    run.start()
    log.append({"minutes": 0.0, "updates": 1})
    state = _state(0)
    run.save(state, {"updates": 1}, files={"replay.npz": lambda p: p.write_text("first")})
    run.save(state, {"updates": 1}, files={"replay.npz": lambda p: p.write_text("second")})
    log.append({"minutes": 0.5, "updates": 2})  # work after the save, then a kill
    meta = json.loads((tmp_path / "run" / "resume.json").read_text())
    assert meta["log_rows"] == {"metrics": 1} and meta["commands"][0].startswith("python x.py")
    assert [p.read_text() for p in (tmp_path / "run").glob("replay.*")] == ["second"]
    (tmp_path / "run" / "replay.000099.npz").write_text("orphan of a save killed before its JSON")

    again = RunFolder(tmp_path / "run", command="python x.py --more", fingerprint={"net": [3, 2]}, tensorboard=False)
    log2 = again.log("metrics")
    loaded, meta = again.load()
    assert [r["updates"] for r in log2.rows()] == ["1"]  # the row of discarded work is gone
    for k, v in state["net"].items():
        torch.testing.assert_close(loaded["net"][k], v, rtol=0, atol=0)
    assert torch.equal(loaded["gen"], state["gen"]) and loaded["nested"][1] == {"x": 1.5}
    assert again.minutes() >= meta["elapsed_s"] / 60.0
    assert again.file("replay.npz", meta).read_text() == "second"
    assert sorted(p.name for p in (tmp_path / "run").glob("replay.*")) == [again.file("replay.npz", meta).name]
    again.start()
    assert len(again.commands) == 2 and "--more" in again.commands[1]


def test_run_folder_refuses_another_network_in_one_line(tmp_path):
    run = RunFolder(tmp_path / "run", command="c", fingerprint={"net": {"hidden": [256, 256]}}, tensorboard=False)
    run.save(_state(0), {})
    other = RunFolder(tmp_path / "run", command="c", fingerprint={"net": {"hidden": [128, 256]}}, tensorboard=False)
    with pytest.raises(ResumeError) as err:
        other.load()
    msg = str(err.value)
    assert "\n" not in msg and "net.hidden[0]=256" in msg and "128" in msg


def test_best_of_schedule_and_selection_score():
    best = BestOf()
    assert best.offer(0.5) and not best.offer(0.4) and best.offer(0.6) and best.best == 0.6
    every = Every(2.0)
    assert every.due(2.0) and not (every.mark(2.0) or every.due(3.9)) and every.due(4.0)
    fast = {"success_visible": 1.0, "success_invisible": 0.9, "time_to_goal_visible": 10.0,
            "time_to_goal_invisible": 11.0}
    slow = {**fast, "time_to_goal_visible": 14.0}
    assert selection_score(fast) > selection_score(slow) > selection_score({**fast, "success_invisible": 0.89})


def test_parse_cells_rejects_bad_specs():
    assert parse_cells("circle:5:4,square:30") == (CrowdCell(kind="circle", num_humans=5, num_envs=4),
                                                   CrowdCell(kind="square", num_humans=30, num_envs=1))
    for bad in ("", "circle", "circle:x", "ring:5", "circle:5:0"):
        with pytest.raises(ValueError):
            parse_cells(bad)


def test_world_mix_rows_are_the_groups_own_worlds_padded():
    """Each group's rows equal a standalone KinematicWorld of that crowd (same seed, same padding), bit for bit."""
    from twin.crowd.kinematic import KinematicWorld, WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    cells = parse_cells("circle:1:2,square:7:3")
    mix = WorldMix(cells, visibility="mixed", max_humans=9)
    alone = [KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind=c.kind, num_humans=c.num_humans),
                                        visibility="mixed", num_envs=c.num_envs, max_humans=9)) for c in cells]
    obs = mix.reset(seed=11)
    ref = [w.reset(seed=11 + g) for g, w in enumerate(alone)]
    rng = np.random.default_rng(0)
    records = 0
    for _ in range(60):
        np.testing.assert_array_equal(obs.human_pos, np.concatenate([r.human_pos for r in ref]))
        np.testing.assert_array_equal(obs.human_mask, np.concatenate([r.human_mask for r in ref]))
        assert obs.human_mask.sum(1).tolist() == [1, 1, 7, 7, 7]
        act = rng.uniform(-1, 1, (5, 2))
        obs, reward, term, trunc, info = mix.step(act)
        outs = [alone[0].step(act[:2]), alone[1].step(act[2:])]
        ref = [o[0] for o in outs]
        np.testing.assert_array_equal(reward, np.concatenate([o[1] for o in outs]))
        np.testing.assert_array_equal(term, np.concatenate([o[2] for o in outs]))
        assert len(info["episodes"]) == sum(len(o[4]["episodes"]) for o in outs)
        records += len(info["episodes"])
    assert records > 0
    with pytest.raises(ValueError, match="max_humans"):
        WorldMix(cells, visibility="visible", max_humans=5)
