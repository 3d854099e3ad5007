"""``student_flow_onnx``: the ONNX Runtime graph matches the torch student for the same noise, same contract."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from policies.base import make_policy
from tests.policies.conftest import random_state

pytest.importorskip("onnxruntime")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("onnx_cache")


@pytest.fixture(scope="module")
def pair(cache):
    return make_policy("student_flow"), make_policy("student_flow_onnx", cache_dir=cache)


@pytest.mark.parametrize(("batch", "humans"), [(1, 5), (7, 3), (16, 10), (3, 30)])
def test_onnx_matches_torch_for_the_same_noise(pair, batch, humans):
    ref, onnx = pair
    rng = np.random.default_rng(batch * 100 + humans)
    state = random_state(batch, humans, rng)
    noise = rng.standard_normal(ref.noise_shape(batch)).astype(np.float32)
    a_onnx = onnx.act_normalised(state, noise)
    assert a_onnx.shape == (batch, 2) and a_onnx.dtype == np.float32
    np.testing.assert_allclose(a_onnx, ref.act_normalised(state, torch.from_numpy(noise)), atol=1e-5, rtol=0)
    np.testing.assert_allclose(onnx.act(state, noise=noise), ref.act(state, noise=noise), atol=1e-5, rtol=0)


def test_onnx_scene_without_humans_is_finite_and_matches(pair):
    ref, onnx = pair
    rng = np.random.default_rng(3)
    state = random_state(4, 6, rng)
    state.human_mask[1] = False  # one scene with every slot padded
    noise = rng.standard_normal(ref.noise_shape(4)).astype(np.float32)
    a = onnx.act_normalised(state, noise)
    assert np.isfinite(a).all()
    np.testing.assert_allclose(a, ref.act_normalised(state, torch.from_numpy(noise)), atol=1e-5, rtol=0)


def test_onnx_act_contract_generator_noise_nfe(pair):
    ref, onnx = pair
    state = random_state(5, 4, np.random.default_rng(1))
    assert onnx.nfe == ref.nfe == 4
    assert onnx.noise_shape(5) == ref.noise_shape(5) == (5, 2)
    # The same seed through policies.noise.draw_noise gives the same noise, hence the same action.
    np.testing.assert_allclose(onnx.act(state, generator=np.random.default_rng(9)),
                               ref.act(state, generator=np.random.default_rng(9)), atol=1e-5, rtol=0)
    np.testing.assert_allclose(onnx.act(state, generator=torch.Generator().manual_seed(2)),
                               ref.act(state, generator=torch.Generator().manual_seed(2)), atol=1e-5, rtol=0)
    speeds = np.linalg.norm(onnx.act(state, generator=0), axis=1)
    assert (speeds <= state.v_pref + 1e-6).all()
    with pytest.raises(ValueError, match="noise must have shape"):
        onnx.act(state, noise=np.zeros((5, 3), np.float32))


def test_onnx_graph_has_dynamic_batch_and_humans(pair):
    onnx_mod = pytest.importorskip("onnx")
    _, pol = pair
    graph = onnx_mod.load(str(pol.onnx_path)).graph
    dims = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in graph.input}
    assert dims["robot"] == ["batch", 6] and dims["humans"] == ["batch", "humans", 5]
    assert dims["mask"] == ["batch", "humans"] and dims["noise"] == ["batch", 2]


def test_corrupted_cached_graph_is_exported_again(cache, pair):
    _, pol = pair
    path = pol.onnx_path
    path.write_bytes(path.read_bytes()[:1000])  # truncated file in the cache: ONNX Runtime could not load it
    again = make_policy("student_flow_onnx", cache_dir=cache)
    assert again.onnx_path == path and path.stat().st_size > 100_000
    sidecar = json.loads(path.with_suffix(".json").read_text())
    assert hashlib.sha256(path.read_bytes()).hexdigest() == sidecar["onnx_sha256"]
    state = random_state(2, 3, np.random.default_rng(4))
    noise = np.zeros((2, 2), np.float32)
    np.testing.assert_allclose(again.act_normalised(state, noise), pol.act_normalised(state, noise), atol=1e-6)


def test_onnx_factory_rejects_unknown_options():
    with pytest.raises(TypeError, match="unknown options"):
        make_policy("student_flow_onnx", runtime="numpy")


@pytest.mark.heavy
def test_onnx_matches_torch_on_1000_rollout_states(tmp_path):
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[3] / "scripts" / "check_onnx.py"
    spec = importlib.util.spec_from_file_location("check_onnx", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--out", str(tmp_path / "check.json")]) == 0
    report = json.loads((tmp_path / "check.json").read_text())
    assert report["states"] == 1000 and report["max_abs_diff"] <= 1e-5
