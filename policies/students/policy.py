"""Students behind the ``Policy`` protocol, their checkpoint files and the teacher-hash check.

``make_policy("student_flow")`` (or ``rectified_flow``, ``consistency``, ``bc_gaussian``) loads
``policies/checkpoints/<name>``. Its JSON records the SHA-256 of the teacher weights it was
distilled from (``teacher.weights_sha256``); loading compares it with the teacher checkpoint
named there (or passed as ``teacher=``) and refuses a mismatch, so a student never runs beside a
teacher it was not distilled from.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.action_space import to_velocity
from policies.batch_invariance import ROW_BLOCK, padded_rows
from policies.checkpoint import CheckpointError, load_checkpoint, read_metadata, save_checkpoint
from policies.nets import StateTensors, robot_features
from policies.noise import draw_noise
from policies.students.model import KINDS, Student, StudentConfig
from twin.contracts import NavState

CHECKPOINTS = Path(__file__).resolve().parent.parent / "checkpoints"
RUNTIMES = ("torch", "numpy")


def numpy_inputs(state: NavState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(robot (B, 6), humans (B, H, 5) with padded slots zero, mask (B, H)) float32 / bool arrays."""
    humans = np.concatenate([state.human_pos, state.human_vel, state.human_radius[..., None]], axis=-1)
    humans = humans.astype(np.float32, copy=False)
    mask = state.human_mask.astype(bool, copy=False)
    if not mask.all():
        humans = humans * mask[..., None]
    return np.ascontiguousarray(robot_features(state), dtype=np.float32), humans, mask


def fast_state_tensors(state: NavState) -> StateTensors:
    """``policies.nets.state_tensors`` without copies where numpy already has the right dtype."""
    robot, humans, mask = numpy_inputs(state)
    return StateTensors(robot=torch.from_numpy(robot), humans=torch.from_numpy(humans), mask=torch.from_numpy(mask))


class StudentPolicy:
    """A distilled student: ``act(state, generator=..., noise=...)`` -> world-frame m/s (B, 2).

    ``noise`` of shape :meth:`noise_shape` (standard normal) gives exact, reproducible actions.
    """

    def __init__(self, model: Student, *, name: str | None = None, metadata: dict | None = None,
                 batch_invariant: bool = True, runtime: str = "torch") -> None:
        if runtime not in RUNTIMES:
            raise ValueError(f"runtime must be one of {RUNTIMES}, got {runtime!r}")
        self.model = model.eval().requires_grad_(False)
        #: "torch" (default) or "numpy" (``policies.students.numpy_runtime``: the same math without
        #: a torch call per operator, for batch-1 control loops).
        self.runtime = runtime
        self._np = None
        if runtime == "numpy":
            from policies.students.numpy_runtime import NumpyStudent

            self._np = NumpyStudent(self.model)
        #: Pad batches to 16 rows (``policies.batch_invariance``, as the teacher does) so that a row's
        #: action does not depend on its batch; off for batch-1 latency measurements.
        self.batch_invariant = bool(batch_invariant)
        self.config = model.config
        self.name = name or model.config.kind
        self.nfe = model.config.nfe
        self.action_space = model.config.action_space
        self.metadata = metadata or {}

    def noise_shape(self, batch: int) -> tuple[int, ...]:
        return self.config.noise_shape(batch)

    def act_normalised(self, state: NavState, noise: torch.Tensor) -> np.ndarray:
        """Goal-frame actions / v_pref (B, 2) float32 in the action domain, for explicit noise."""
        b = state.batch_size
        if self._np is not None:
            return self._np.sample(*numpy_inputs(state), np.asarray(noise, dtype=np.float32))
        if self.batch_invariant and b % ROW_BLOCK:
            rows = padded_rows(b)
            state, noise = state.select(rows), noise[torch.from_numpy(rows)]
        with torch.inference_mode():
            return self.model.sample(fast_state_tensors(state), noise).numpy()[:b]

    def act(self, state: NavState, *, generator: Any = None, noise: np.ndarray | torch.Tensor | None = None
            ) -> np.ndarray:
        shape = self.noise_shape(state.batch_size)
        if noise is None:
            noise_t = draw_noise(shape, generator)
        else:
            noise_t = torch.from_numpy(np.array(noise, dtype=np.float32))
            if tuple(noise_t.shape) != shape:
                raise ValueError(f"noise must have shape {shape}, got {tuple(noise_t.shape)}")
        return to_velocity(self.act_normalised(state, noise_t), state.v_pref, state.goal_heading, self.action_space)


def teacher_sha256(teacher_checkpoint: str | os.PathLike) -> str:
    """SHA-256 of a teacher's weights as its own JSON records it (verified against the file on load)."""
    return read_metadata(teacher_checkpoint)["weights_sha256"]


def save_student(path: str | os.PathLike, model: Student, metadata: dict) -> Path:
    """Write a student checkpoint; `metadata` must say which teacher (``teacher.weights_sha256``)."""
    if "weights_sha256" not in metadata.get("teacher", {}):
        raise ValueError("student metadata needs teacher.weights_sha256")
    meta = {"policy": model.config.kind, "student_config": model.config.to_dict(), **metadata}
    return save_checkpoint(path, {f"student.{k}": v for k, v in model.state_dict().items()}, meta)


def load_student_model(checkpoint: str | os.PathLike, *, teacher: str | os.PathLike | None = None
                       ) -> tuple[Student, dict]:
    """(model, metadata) of a student checkpoint after checking its weights and its teacher's hash."""
    tensors, meta = load_checkpoint(checkpoint)
    if "student_config" not in meta or "teacher" not in meta:
        raise CheckpointError(f"{checkpoint}: not a student checkpoint (no 'student_config' / 'teacher')")
    recorded = meta["teacher"].get("weights_sha256")
    teacher_path = teacher if teacher is not None else _resolve(meta["teacher"].get("checkpoint"), checkpoint)
    try:
        _, teacher_meta = load_checkpoint(teacher_path)
    except CheckpointError as err:
        raise CheckpointError(f"{checkpoint}: cannot verify its teacher {teacher_path}: {err}") from err
    actual = teacher_meta["weights_sha256"]
    if actual != recorded:
        raise CheckpointError(
            f"{checkpoint} was distilled from a teacher with SHA-256 {str(recorded)[:16]}..., but {teacher_path} "
            f"has {actual[:16]}...: re-distil with scripts/distill.py --teacher {teacher_path}")
    model = Student(StudentConfig.from_dict(meta["student_config"]))
    state = {k[len("student."):]: v for k, v in tensors.items() if k.startswith("student.")}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise CheckpointError(f"{checkpoint}: weights do not match the student config: {err}") from err
    model.refresh()
    return model.eval(), meta


def _resolve(recorded: str | None, checkpoint: str | os.PathLike) -> Path:
    """The teacher path recorded in a student's JSON: relative to the student's folder, else the shipped one."""
    if not recorded:
        return CHECKPOINTS / "teacher_qsm"
    p = Path(recorded)
    return p if p.is_absolute() else Path(checkpoint).resolve().parent / p


def load_student(kind: str, *, checkpoint: str | os.PathLike | None = None, teacher: str | os.PathLike | None = None,
                 device: str = "cpu", runtime: str = "torch", steps: int | None = None,
                 **unused: Any) -> StudentPolicy:
    """Registry factory: the shipped (or given) checkpoint of `kind` as a StudentPolicy.

    ``steps`` samples the same weights with another number of Euler steps (flows) or the first
    `steps` levels of the consistency chain (e.g. ``steps=1``: one-step students).
    """
    if unused:
        raise TypeError(f"load_student got unknown options {sorted(unused)}")
    if device != "cpu":
        raise ValueError(f"students run on the CPU only, got device={device!r}")
    if kind not in KINDS:
        raise ValueError(f"student kind must be one of {KINDS}, got {kind!r}")
    model, meta = load_student_model(checkpoint if checkpoint is not None else CHECKPOINTS / kind, teacher=teacher)
    if model.config.kind != kind:
        raise CheckpointError(f"{checkpoint} holds a {model.config.kind!r} student, not {kind!r}")
    if steps is not None and steps != model.config.steps:
        model = with_steps(model, steps)
    return StudentPolicy(model, name=kind, metadata=meta, runtime=runtime)


def with_steps(model: Student, steps: int) -> Student:
    """The same weights with `steps` sampler steps (consistency: the first `steps` chain levels)."""
    from dataclasses import replace

    cfg = model.config
    if cfg.kind == "bc_gaussian":
        raise ValueError("bc_gaussian has no sampler steps")
    if cfg.kind == "consistency":
        if not 1 <= steps <= len(cfg.chain_levels):
            raise ValueError(f"steps must be in [1, {len(cfg.chain_levels)}] for this consistency chain, got {steps}")
        new_cfg = replace(cfg, steps=steps, chain_levels=cfg.chain_levels[:steps])
    else:
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        new_cfg = replace(cfg, steps=steps)
    other = Student(new_cfg)
    other.load_state_dict(model.state_dict())
    other.refresh()
    return other.eval()


#: Registry factories: ``load_student`` bound to each kind (``policies.base.policy_options`` sees its keywords).
load_student_flow = functools.partial(load_student, "student_flow")
load_rectified_flow = functools.partial(load_student, "rectified_flow")
load_consistency = functools.partial(load_student, "consistency")
load_bc_gaussian = functools.partial(load_student, "bc_gaussian")


def reference_inputs(policy: StudentPolicy, batch: int = 8, humans: int = 10) -> tuple[NavState, np.ndarray]:
    """Fixed synthetic states and noise (seed 0) on which a shipped student's actions are recorded."""
    rng = np.random.default_rng(0)
    mask = np.ones((batch, humans), bool)
    mask[: batch // 2, humans // 2:] = False  # half the scenes with padded slots
    pos = rng.uniform(-4, 4, (batch, humans, 2)).astype(np.float32) * mask[..., None]
    vel = rng.uniform(-1, 1, (batch, humans, 2)).astype(np.float32) * mask[..., None]
    state = NavState(
        goal_dist=rng.uniform(0.5, 8.0, batch).astype(np.float32), v_pref=np.ones(batch, np.float32),
        robot_radius=np.full(batch, 0.3, np.float32), robot_vel=rng.uniform(-1, 1, (batch, 2)).astype(np.float32),
        goal_heading=rng.uniform(-np.pi, np.pi, batch), human_pos=pos, human_vel=vel,
        human_radius=np.where(mask, 0.3, 0.0).astype(np.float32), human_mask=mask)
    noise = rng.standard_normal(policy.noise_shape(batch)).astype(np.float32)
    return state, noise
