"""Rerun recordings: read back with rerun's own API, contents checked against what the loop produced."""

import numpy as np
import pytest

rr = pytest.importorskip("rerun")


class _Keep:
    def __init__(self):
        self.frames = []

    def on_frame(self, frame):
        self.frames.append(frame)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from policies.base import make_policy
    from twin.crowd.scenarios import ScenarioConfig
    from twin.latency import LatencyModel
    from twin.loop import LoopConfig, make_world, run_episode
    from twin.viz.rerun_log import RerunRecorder

    cfg = LoopConfig(scenario=ScenarioConfig(kind="circle", num_humans=2), perception="lidar", wheels="fast",
                     latency=LatencyModel.parse("jetson-agx-orin"))
    world = make_world(cfg)
    path = tmp_path_factory.mktemp("rrd") / "ep.rrd"
    keep = _Keep()
    with RerunRecorder(path) as rec:
        record = run_episode(world, make_policy("orca"), cfg, seed=0, episode=0, observers=[rec, keep])
    return path, record, keep.frames, world


def _chunks(path):
    import rerun.chunk as rc

    out = {}
    for ch in rc.RrdReader(str(path)).store().stream():
        out.setdefault(ch.entity_path, []).append(ch)
    return out


def _column(chunks, name):
    import pyarrow as pa

    batches = [c.to_record_batch() for c in chunks]
    return pa.concat_arrays([b.column(b.schema.get_field_index(name)) for b in batches]).to_pylist()


def test_rrd_holds_every_stream_on_the_sim_timeline(recorded):
    path, record, frames, _ = recorded
    chunks = _chunks(path)
    ep = "/seed0_ep0"
    for entity in ("world/rover", "world/rover/lidar/scan", "world/rover/lidar/detections", "world/tracks",
                   "world/velocity/command", "world/velocity/achieved", "metrics/latency_s", "metrics/reward"):
        assert f"{ep}/{entity}" in chunks, entity
        assert all("sim_time" in c.timeline_names for c in chunks[f"{ep}/{entity}"])
    # One reward per policy step, one latency per action computed.
    assert len(_column(chunks[f"{ep}/metrics/reward"], "Scalars:scalars")) == record.steps
    latencies = [v[0] for v in _column(chunks[f"{ep}/metrics/latency_s"], "Scalars:scalars")]
    np.testing.assert_allclose(latencies, record.latencies_s)
    rewards = [v[0] for v in _column(chunks[f"{ep}/metrics/reward"], "Scalars:scalars")]
    np.testing.assert_allclose(rewards, [f.reward for f in frames if f.reward is not None])


def test_rover_pose_and_tracks_match_the_loop(recorded):
    path, _, frames, _ = recorded
    chunks = _chunks(path)
    trans = np.array(_column(chunks["/seed0_ep0/world/rover"], "Transform3D:translation")).reshape(-1, 3)
    truth = np.array([f.truth.robot_pose_world[:2] for f in frames])
    np.testing.assert_allclose(trans[:, :2], truth, atol=1e-5)
    times = _column(chunks["/seed0_ep0/world/rover"], "sim_time")
    seconds = [t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9 for t in times]
    np.testing.assert_allclose(seconds, [f.time_s for f in frames], atol=1e-6)
    labels = _column(chunks["/seed0_ep0/world/tracks"], "Points3D:labels")
    ids = [[f"#{i}" for i in f.tracks.ids] for f in frames if f.tracks is not None]
    assert labels == ids and any(ids)


def test_rover_meshes_come_from_the_trimesh_assets(recorded):
    import trimesh

    from twin.world.rover_model import MESH_DIR

    path, _, _, _ = recorded
    chunks = _chunks(path)
    mesh = chunks["/seed0_ep0/world/rover/mesh/chassis_visual"]
    verts = [c for c in mesh if "Mesh3D:vertex_positions" in c.to_record_batch().schema.names]
    got = np.array(_column(verts, "Mesh3D:vertex_positions")[0])
    np.testing.assert_allclose(got, trimesh.load(MESH_DIR / "chassis.stl", force="mesh").vertices, atol=1e-6)


def test_mesh_placement_matches_the_compiled_model(recorded):
    from twin.viz.rerun_log import rover_mesh_placements

    _, _, _, world = recorded
    m, d = world.model, world.data
    cb = m.body("rover/chassis").id
    R, P = d.xmat[cb].reshape(3, 3), d.xpos[cb]
    placements = rover_mesh_placements(m, d)
    assert {p["part"] for p in placements} == {"chassis", "mast", "lidar", "wheel_hub"}
    for p in placements:
        g = m.geom("rover/" + p["name"]).id
        mid = m.geom_dataid[g]
        compiled = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        want = d.geom_xpos[g] + compiled @ d.geom_xmat[g].reshape(3, 3).T
        got = P + (p["vertices"] @ p["rotation"].T + p["translation"]) @ R.T
        np.testing.assert_allclose(np.sort(got, axis=0), np.sort(want, axis=0), atol=1e-5)
