"""Students: the prior's likelihood, the flow on a toy target, NFE accounting, checkpoint checks."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import torch

from policies.checkpoint import CheckpointError, save_checkpoint
from policies.nets import EncoderConfig
from policies.students.heads import HeadConfig
from policies.students.model import KINDS, Student, StudentConfig
from policies.students.policy import StudentPolicy, load_student, load_student_model, save_student
from policies.students.train import ConsistencyLoss, FitConfig, fit, flow_loss, prior_loss
from tests.policies.conftest import random_state

ENC = EncoderConfig(human_hidden=16, attention_hidden=16, feature_dim=16, embed_dim=8)


def tiny(kind: str, covariance: str = "full", hidden=(64, 64)) -> Student:
    head = HeadConfig(embed_dim=8, hidden=hidden, covariance=covariance)
    return Student(StudentConfig(kind=kind, encoder=ENC, head=head, steps=0 if kind == "bc_gaussian" else 3))


def bimodal(n: int, rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Constant embedding; actions from two modes along the diagonal (strongly correlated moments)."""
    sign = rng.choice([-1.0, 1.0], n)[:, None]
    a = 0.5 * sign * np.array([[1.0, 1.0]]) / np.sqrt(2) + 0.05 * rng.standard_normal((n, 2))
    return torch.zeros(n, 8), torch.tensor(a, dtype=torch.float32)


def test_prior_likelihood_improves_on_bimodal_target_and_full_beats_diagonal(rng, tmp_path):
    z, a = bimodal(4096, rng)
    zv, av = bimodal(2048, np.random.default_rng(1))
    # The best single Gaussian is the moment-matched one: its NLL bounds what any prior can reach.
    cov = np.cov(a.numpy().T)
    r = av.numpy() - a.numpy().mean(0)
    best = float(np.mean(0.5 * np.einsum("ni,ij,nj->n", r, np.linalg.inv(cov), r))
                 + 0.5 * np.log(np.linalg.det(cov)) + np.log(2 * np.pi))
    nll = {}
    for cov_kind in ("full", "diag"):
        m = tiny("bc_gaussian", cov_kind, hidden=(32, 32))
        with torch.no_grad():
            before = float(m.prior.nll(zv, av).mean())
        rows = fit(m, m.prior, prior_loss, {"embedding": z, "action": a}, {"embedding": zv, "action": av},
                   FitConfig(iterations=300, batch_size=256, lr=1e-2, lr_final=1e-4, log_every=300),
                   run_dir=tmp_path / cov_kind)
        nll[cov_kind] = rows[-1]["val_loss"]
        assert nll[cov_kind] < before - 0.5
    assert nll["full"] < best + 0.05
    assert nll["full"] < nll["diag"] - 0.3  # the correlated target needs the off-diagonal term


def with_steps(m: Student, steps: int) -> Student:
    """The same weights sampled with another number of Euler steps."""
    other = Student(replace(m.config, steps=steps))
    other.load_state_dict(m.state_dict())
    return other.eval()


def test_flow_maps_prior_samples_onto_toy_target(rng, tmp_path):
    """Student flow from a fixed (mismatched) Gaussian prior onto a correlated Gaussian target.

    With deterministically paired (optimal-transport) samples the paths are straight and 3 Euler
    steps land on the target; with independent pairs the learned field still transports the
    prior onto the target (50 steps), but 3 steps shrink the spread: the reason pairing matters.
    """
    m = tiny("student_flow", hidden=(32, 32))
    std_p = 0.3
    with torch.no_grad():  # prior: N((0.2, 0), 0.3^2 I) whatever the state
        last = m.prior.net[-1]
        last.weight.zero_()
        sp = float(np.log(np.expm1(std_p - m.config.head.min_std)))
        last.bias.copy_(torch.tensor([0.2, 0.0, sp, sp, 0.0]))
    mean = np.array([-0.3, 0.4])
    chol = np.array([[0.25, 0.0], [0.15, 0.1]])
    target_cov = chol @ chol.T
    n = 4096
    z = torch.zeros(n, 8)
    eps = torch.randn(n, 2)
    with torch.no_grad():
        x1 = m.prior.sample(z, eps)
    paired = torch.tensor(mean + eps.numpy().astype(np.float64) @ chol.T, dtype=torch.float32)
    independent = torch.tensor(mean + rng.standard_normal((n, 2)) @ chol.T, dtype=torch.float32)
    fitted = {}
    for name, a in (("paired", paired), ("independent", independent)):
        torch.manual_seed(0)
        f = tiny("student_flow", hidden=(32, 32))
        f.prior.load_state_dict(m.prior.state_dict())
        data = {"embedding": z, "start": x1, "end": a}
        fit(f, f.field, flow_loss("start", "end"), data, {k: v[:256] for k, v in data.items()},
            FitConfig(iterations=600, batch_size=256, lr=3e-3, lr_final=1e-4, log_every=600),
            run_dir=tmp_path / name)
        fitted[name] = f

    def moments(model: Student, steps: int):
        with torch.no_grad():
            out = with_steps(model, steps).sample_from_embedding(z, torch.randn(n, 2)).numpy()
        return out.mean(0), np.cov(out.T)

    for model, steps in ((fitted["paired"], 3), (fitted["independent"], 50)):
        mu, cov = moments(model, steps)
        assert np.abs(mu - mean).max() < 0.03
        assert np.abs(cov - target_cov).max() < 0.012
    _, cov3 = moments(fitted["independent"], 3)
    assert np.trace(cov3) < 0.75 * np.trace(target_cov)


def count_calls(model: Student) -> list[int]:
    calls = [0]
    hook = lambda *_: calls.__setitem__(0, calls[0] + 1)  # noqa: E731
    if model.prior is not None:
        model.prior.net.register_forward_hook(hook)
    if model.field is not None:
        model.field.head.register_forward_hook(hook)
    return calls


@pytest.mark.parametrize("kind", KINDS)
def test_declared_nfe_equals_network_calls(kind, rng):
    m = tiny(kind)
    policy = StudentPolicy(m)
    calls = count_calls(m)
    s = random_state(5, 4, rng)
    policy.act(s, generator=np.random.default_rng(0))
    assert calls[0] == policy.nfe == {"bc_gaussian": 1, "student_flow": 4}.get(kind, 3)


@pytest.mark.parametrize("kind", KINDS)
def test_explicit_noise_gives_exact_answers_and_generators_reproduce(kind, rng):
    policy = StudentPolicy(tiny(kind))
    s = random_state(6, 4, rng)
    noise = np.random.default_rng(3).standard_normal(policy.noise_shape(6))
    a1, a2 = policy.act(s, noise=noise), policy.act(s, noise=noise)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(policy.act(s, generator=np.random.default_rng(5)),
                                  policy.act(s, generator=np.random.default_rng(5)))
    assert np.all(np.linalg.norm(a1, axis=1) <= 1.0 + 1e-6)  # v_pref = 1: inside the speed disk
    with pytest.raises(ValueError, match="noise must have shape"):
        policy.act(s, noise=np.zeros((6, 7)))


def test_consistency_is_identity_at_the_clean_level():
    m = tiny("consistency")
    x = torch.randn(10, 2)
    out = m.consistency_fn(m.field.condition(torch.randn(10, 8)), x, torch.full((10,), -1))
    torch.testing.assert_close(out, x)
    loss = ConsistencyLoss(m, (99, 50, 0))
    path = torch.randn(32, 4, 2)
    batch = {"embedding": torch.randn(32, 8), "ode_path": path}
    assert float(loss(m, batch, torch.Generator().manual_seed(0)).detach()) >= 0


def fake_teacher(tmp_path, value: float = 0.0):
    return save_checkpoint(tmp_path / "teacher", {"w": torch.full((3,), value)}, {"teacher_config": {}})


def test_checkpoint_round_trip_teacher_hash_and_corruption(tmp_path, rng):
    fake_teacher(tmp_path)
    from policies.checkpoint import read_metadata

    sha = read_metadata(tmp_path / "teacher")["weights_sha256"]
    m = tiny("student_flow")
    save_student(tmp_path / "student", m, {"teacher": {"checkpoint": "teacher", "weights_sha256": sha}})
    policy = load_student("student_flow", checkpoint=tmp_path / "student")
    s = random_state(3, 4, rng)
    noise = np.random.default_rng(1).standard_normal((3, 2))
    np.testing.assert_allclose(policy.act(s, noise=noise), StudentPolicy(m).act(s, noise=noise), atol=1e-6)
    with pytest.raises(CheckpointError, match="holds a 'student_flow' student"):
        load_student("consistency", checkpoint=tmp_path / "student")
    # A different teacher at the recorded path: refused, naming the hashes.
    shutil.copy(tmp_path / "student.json", tmp_path / "keep.json")
    fake_teacher(tmp_path, 1.0)
    with pytest.raises(CheckpointError, match="distilled from a teacher with SHA-256"):
        load_student("student_flow", checkpoint=tmp_path / "student")
    fake_teacher(tmp_path, 0.0)
    load_student("student_flow", checkpoint=tmp_path / "student")
    # A flipped byte in the weights.
    w = tmp_path / "student.safetensors"
    raw = bytearray(w.read_bytes())
    raw[-5] ^= 0xFF
    w.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="modified"):
        load_student_model(tmp_path / "student")


def test_fit_resumes_where_it_stopped(tmp_path, rng):
    z, a = bimodal(1024, rng)
    data = {"embedding": z, "action": a}
    cfg = FitConfig(iterations=40, batch_size=64, log_every=10, save_every=20)
    full = tiny("bc_gaussian")
    ref = fit(full, full.prior, prior_loss, data, data, cfg, run_dir=tmp_path / "a")
    torch.manual_seed(0)
    part = tiny("bc_gaussian")
    fit(part, part.prior, prior_loss, data, data, FitConfig(iterations=20, batch_size=64, log_every=10,
                                                            save_every=20), run_dir=tmp_path / "tmp")
    # Continue from the state saved at iteration 20 of the 40-iteration run.
    torch.manual_seed(0)
    first = tiny("bc_gaussian")
    meta_dir = tmp_path / "b"
    fit(first, first.prior, prior_loss, data, data, FitConfig(iterations=40, batch_size=64, log_every=10,
                                                              save_every=20), run_dir=meta_dir)
    resumed = tiny("bc_gaussian")
    state = json.loads((meta_dir / "resume.json").read_text())
    assert state["iteration"] == 20
    rows = fit(resumed, resumed.prior, prior_loss, data, data, cfg, run_dir=meta_dir)
    assert [r["iteration"] for r in rows] == [10, 20, 30, 40]
    assert rows[-1]["val_loss"] == pytest.approx(ref[-1]["val_loss"], abs=1e-6)


@pytest.mark.parametrize("kind", ["student_flow", "consistency"])
def test_rows_do_not_depend_on_their_batch(kind, rng):
    policy = StudentPolicy(tiny(kind))
    s = random_state(37, 6, rng)
    noise = np.random.default_rng(2).standard_normal(policy.noise_shape(37)).astype(np.float32)
    full = policy.act(s, noise=noise)
    for b in (1, 5, 16, 21):
        idx = np.arange(b)
        np.testing.assert_array_equal(policy.act(s.select(idx), noise=noise[idx]), full[:b])


# The covariance kind only matters for the kinds with a prior (rectified flow and consistency have none).
@pytest.mark.parametrize("kind,covariance", [(k, c) for k in KINDS for c in ("full", "diag")
                                             if c == "full" or k not in ("rectified_flow", "consistency")])
def test_numpy_runtime_matches_torch(kind, covariance, rng):
    m = tiny(kind, covariance)
    with torch.no_grad():  # non-trivial weights everywhere, including the off-diagonal term
        for p in m.parameters():
            p.add_(0.3 * torch.randn_like(p))
    torch_policy, numpy_policy = StudentPolicy(m), StudentPolicy(m, runtime="numpy")
    for batch, humans in ((1, 5), (40, 7)):
        s = random_state(batch, humans, rng)
        noise = rng.standard_normal(torch_policy.noise_shape(batch))
        np.testing.assert_allclose(numpy_policy.act(s, noise=noise), torch_policy.act(s, noise=noise), atol=1e-5)
    empty = random_state(3, 4, rng, masked=1.1)  # no humans at all
    noise = rng.standard_normal(torch_policy.noise_shape(3))
    np.testing.assert_allclose(numpy_policy.act(empty, noise=noise), torch_policy.act(empty, noise=noise), atol=1e-5)
    # No human slot at all (the perception estimate when no track is confirmed): an (B, 0, 7) array.
    import dataclasses

    none = dataclasses.replace(empty, human_pos=empty.human_pos[:, :0], human_vel=empty.human_vel[:, :0],
                               human_radius=empty.human_radius[:, :0], human_mask=empty.human_mask[:, :0])
    np.testing.assert_allclose(numpy_policy.act(none, noise=noise), torch_policy.act(none, noise=noise), atol=1e-5)


def test_distill_script_refuses_bad_input_before_work(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[3] / "scripts" / "distill.py"
    out = subprocess.run([sys.executable, str(script), "--teacher", str(tmp_path / "missing"), "--run-dir",
                          str(tmp_path / "run")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert "error: --teacher" in out.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("kind, steps, nfe", [("student_flow", 1, 2), ("rectified_flow", 1, 1), ("consistency", 1, 1),
                                              ("consistency", 2, 2)])
def test_fewer_steps_reuse_the_weights_and_count_their_nfe(kind, steps, nfe, rng):
    from policies.students.policy import with_steps

    m = tiny(kind)
    short = with_steps(m, steps)
    policy = StudentPolicy(short)
    calls = count_calls(short)
    policy.act(random_state(4, 3, rng), generator=np.random.default_rng(0))
    assert calls[0] == policy.nfe == nfe
    torch.testing.assert_close(short.field.head[1][0].weight, m.field.head[1][0].weight)
    with pytest.raises(ValueError, match="steps"):
        with_steps(m, 0)
