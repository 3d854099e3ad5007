"""The QSM diffusion teacher behind the ``Policy`` protocol, and its checkpoint loader.

``make_policy("teacher_qsm", nfe=100, sampler="ddpm")`` loads the shipped weights
(``policies/checkpoints/teacher_qsm``) and samples with `nfe` network evaluations per action:
DDPM ancestral (the training sampler) or DDIM (eta = 0, the probability-flow ODE). The actor
works in the goal frame on actions normalised by v_pref; :meth:`TeacherPolicy.act` returns
world-frame velocities in m/s through the checkpoint's action space (``policies.action_space``:
the speed disk; checkpoints written before it existed use the legacy ``box_clip``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from policies.action_space import DEFAULT_ACTION_SPACE, check_action_space, to_velocity
from policies.batch_invariance import ROW_BLOCK, padded_rows
from policies.checkpoint import CheckpointError, check_normalisation, load_checkpoint
from policies.nets import FEATURE_SCALE, ROBOT_SCALE, StateTensors, state_tensors
from policies.noise import draw_noise
from policies.teacher.diffusion import Schedule, ddim_sample, ddpm_sample
from policies.teacher.model import Actor, TeacherConfig
from twin.contracts import NavState

#: The shipped teacher (stem of the .safetensors/.json pair).
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "teacher_qsm"
SAMPLERS = ("ddpm", "ddim")


@torch.no_grad()
def sample_actions(
    actor: Actor, schedule: Schedule, s: StateTensors, noise: torch.Tensor, *, nfe: int, sampler: str,
    space: str = DEFAULT_ACTION_SPACE,
) -> torch.Tensor:
    """Normalised goal-frame actions (B, 2) in the domain of `space`; the state is encoded once for all steps."""
    c = actor.condition(actor.encode(s))
    table = actor.time_table()

    def eps_fn(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return actor.eps_from(c, x, t, table)

    if sampler == "ddpm":
        return ddpm_sample(eps_fn, noise, schedule, nfe, space=space)
    if sampler == "ddim":
        return ddim_sample(eps_fn, noise, schedule, nfe, space=space)
    raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")


class TeacherPolicy:
    """QSM diffusion policy: ``act(state, generator=..., noise=...)`` -> world-frame m/s (B, 2).

    ``generator`` is anything :func:`policies.noise.draw_noise` takes; with per-row noise
    (``twin.noise.EpisodeNoise``) each row's action depends only on its own state and key.

    ``noise`` (B, nfe, 2) (see ``policies.teacher.diffusion``) gives exact, reproducible actions;
    for DDIM a (B, 2) start sample is accepted as well.
    """

    name = "teacher_qsm"

    def __init__(
        self, actor: Actor, *, nfe: int = 100, sampler: str = "ddpm", device: str = "cpu",
        metadata: dict | None = None, action_space: str = DEFAULT_ACTION_SPACE, batch_invariant: bool = True,
    ) -> None:
        self.action_space = check_action_space(action_space)
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        num_timesteps = actor.config.schedule.num_timesteps
        if not 1 <= nfe <= num_timesteps:
            raise ValueError(f"nfe must be in [1, {num_timesteps}], got {nfe}")
        self.actor = actor.to(device).eval()
        self.schedule = Schedule(actor.config.schedule, device=device)
        self.nfe = int(nfe)
        self.sampler = sampler
        self.device = device
        self.metadata = metadata or {}
        self.batch_invariant = bool(batch_invariant)

    def noise_shape(self, batch: int) -> tuple[int, int, int]:
        return (batch, self.nfe, 2)

    def act_normalised(self, state: NavState, noise: torch.Tensor) -> np.ndarray:
        """Goal-frame actions divided by v_pref (B, 2) float32, in the action domain, for explicit noise.

        With ``batch_invariant`` the batch is padded to a multiple of 16 rows
        (``policies.batch_invariance``), so each row's action is bit-identical whatever batch it is in.
        """
        b = state.batch_size
        if self.batch_invariant and b % ROW_BLOCK:
            rows = padded_rows(b)
            state, noise = state.select(rows), noise[torch.from_numpy(rows)]
        s = state_tensors(state, self.device)
        x = sample_actions(self.actor, self.schedule, s, noise.to(self.device), nfe=self.nfe, sampler=self.sampler,
                           space=self.action_space)
        return x[:b].cpu().numpy()

    def act(
        self, state: NavState, *, generator: Any = None, noise: np.ndarray | torch.Tensor | None = None
    ) -> np.ndarray:
        b = state.batch_size
        if noise is None:
            noise_t = draw_noise(self.noise_shape(b), generator)
        else:
            noise_t = torch.as_tensor(np.asarray(noise, dtype=np.float32))
            if self.sampler == "ddim" and noise_t.ndim == 2:
                noise_t = noise_t[:, None, :]
            ok = noise_t.ndim == 3 and noise_t.shape[0] == b and noise_t.shape[2] == 2
            ok = ok and (noise_t.shape[1] == self.nfe or (self.sampler == "ddim" and noise_t.shape[1] >= 1))
            if not ok:
                raise ValueError(f"noise must have shape {self.noise_shape(b)}, got {tuple(noise_t.shape)}")
        x = self.act_normalised(state, noise_t)
        return to_velocity(x, state.v_pref, state.goal_heading, self.action_space)


def actor_from_tensors(tensors: dict[str, torch.Tensor], config: TeacherConfig) -> Actor:
    """An Actor with the `actor.`-prefixed weights of a checkpoint."""
    actor = Actor(config)
    state = {k[len("actor."):]: v for k, v in tensors.items() if k.startswith("actor.")}
    try:
        actor.load_state_dict(state, strict=True)
    except RuntimeError as err:
        raise CheckpointError(f"checkpoint weights do not match the teacher config: {err}") from err
    return actor


def load_teacher(
    *, nfe: int = 100, sampler: str = "ddpm", checkpoint: str | os.PathLike | None = None, device: str = "cpu",
    **unused: Any,
) -> TeacherPolicy:
    """Registry factory of ``teacher_qsm``: the shipped (or given) checkpoint as a TeacherPolicy."""
    if unused:
        raise TypeError(f"load_teacher got unknown options {sorted(unused)}")
    stem = checkpoint if checkpoint is not None else DEFAULT_CHECKPOINT
    tensors, meta = load_checkpoint(stem)
    if "teacher_config" not in meta:
        raise CheckpointError("checkpoint metadata has no 'teacher_config'")
    check_normalisation(meta, {"joint_feature_scale": list(FEATURE_SCALE), "robot_feature_scale": list(ROBOT_SCALE)},
                        where=f"teacher checkpoint {stem}")
    actor = actor_from_tensors(tensors, TeacherConfig.from_dict(meta["teacher_config"]))
    return TeacherPolicy(actor, nfe=nfe, sampler=sampler, device=device, metadata=meta,
                         action_space=checkpoint_action_space(meta))


def checkpoint_action_space(meta: dict) -> str:
    """The action space a checkpoint was trained in (``box_clip`` for checkpoints that predate the key)."""
    return check_action_space(meta.get("normalisation", {}).get("action_space", "box_clip"))
