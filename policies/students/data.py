"""Distillation data: states from teacher rollouts in the batched kinematic world, labelled by the teacher.

States come from the teacher (DDPM, ``teacher_nfe`` steps) driving B parallel episodes of every
group of the scenario mix (circle/square crossing, several crowd sizes, robot visible and
invisible) on training seeds disjoint from the evaluation seeds. Each visited state is stored as
its teacher embedding (the students share the teacher's frozen encoder), with:

* ``action``: the teacher's own action there (DDPM from standard noise): the prior's target, and
  the unpaired flow ablation's;
* ``ode_start`` / ``ode_path``: standard normal x_{T-1} and the teacher's probability-flow ODE
  (DDIM, every level) through it, recorded on the consistency grid ``ODE_GRID`` and at the
  clean end: rectified flow pairs (start, end) and consistency-distillation neighbours;
* ``paired_start`` / ``paired_action`` (added once the prior exists, :func:`label_paired`): a prior
  sample x_T and the teacher's DDPM reverse process started from it (Algorithm 1, line 9).

Everything is computed in large batches once and saved to disk; training never calls the teacher.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import torch

from policies.action_space import to_velocity
from policies.nets import state_tensors
from policies.teacher.diffusion import ddim_sample, ddpm_sample, sampling_timesteps
from policies.teacher.policy import TeacherPolicy
from twin.validation import require_int

#: Teacher levels at which the ODE path is stored (the consistency model's discretisation), then -1.
ODE_GRID: tuple[int, ...] = tuple(sampling_timesteps(20, 100))
#: The evaluation scenes' crowd sizes (figures 4 and 5).
DEFAULT_GROUPS: tuple[tuple[str, int, str], ...] = tuple(
    (kind, n, vis) for kind, sizes in (("circle", (5, 10, 15, 20)), ("square", (5, 10, 20, 30)))
    for n in sizes for vis in ("visible", "invisible"))
#: Training states use seeds TRAIN_SEED + group index (the evaluation uses seed 0, validation VALIDATION_SEED).
TRAIN_SEED = 1000
VALIDATION_SEED = 100_000


@dataclass(frozen=True, kw_only=True)
class DataConfig:
    """How many teacher episodes per scenario group, the teacher's NFE, chunking and the held-out share."""

    episodes_per_group: int = 96
    teacher_nfe: int = 100
    chunk: int = 8192
    #: Episodes with ``episode_id % holdout_every == holdout_every - 1`` form the validation split.
    holdout_every: int = 10
    seed: int = TRAIN_SEED

    def __post_init__(self) -> None:
        for name in ("episodes_per_group", "teacher_nfe", "chunk", "holdout_every"):
            require_int(self, name, minimum=1)


def teacher_eps_fn(teacher: TeacherPolicy, z: torch.Tensor) -> Callable:
    actor = teacher.actor
    c = actor.condition(z)
    table = actor.time_table()
    return lambda x, t: actor.eps_from(c, x, t, table)


@torch.no_grad()
def collect_states(teacher: TeacherPolicy, groups=DEFAULT_GROUPS, config: DataConfig = DataConfig(),
                   progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """Teacher rollouts: embeddings (N, E), the teacher's actions (N, 2), group, episode and step of each state."""
    from twin.crowd.kinematic import KinematicWorld, WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    out: dict[str, list] = {"embedding": [], "action": [], "group": [], "episode": [], "step": []}
    for g, (kind, n, vis) in enumerate(groups):
        e = config.episodes_per_group
        world = KinematicWorld(WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=n), visibility=vis,
                                           num_envs=e, autoreset=False))
        seed = config.seed + g
        obs = world.reset(seed=seed, episode_ids=np.arange(e))
        rng = np.random.default_rng([seed, 7])
        step = 0
        while not world.all_done:
            rows = np.nonzero(world.active)[0]
            z = teacher.actor.encode(state_tensors(obs))
            noise = torch.from_numpy(rng.standard_normal((e, config.teacher_nfe, 2)).astype(np.float32))
            x = ddpm_sample(teacher_eps_fn(teacher, z), noise, teacher.schedule, config.teacher_nfe,
                            space=teacher.action_space).numpy()
            out["embedding"].append(z.numpy()[rows])
            out["action"].append(x[rows])
            out["group"].append(np.full(rows.size, g, np.int16))
            out["episode"].append(rows.astype(np.int32))
            out["step"].append(np.full(rows.size, step, np.int16))
            obs, *_ = world.step(to_velocity(x, obs.v_pref, obs.goal_heading, teacher.action_space))
            step += 1
        if progress is not None:
            progress(g)
    data = {k: np.concatenate(v) for k, v in out.items()}
    data["validation"] = data["episode"] % config.holdout_every == config.holdout_every - 1
    return data


@torch.no_grad()
def label_ode(teacher: TeacherPolicy, embedding: np.ndarray, *, seed: int, chunk: int = 8192,
              grid: tuple[int, ...] = ODE_GRID) -> tuple[np.ndarray, np.ndarray]:
    """(start (N, 2), path (N, len(grid) + 1, 2)): the teacher's full-resolution DDIM ODE from standard noise."""
    rng = np.random.default_rng([seed, 11])
    start = rng.standard_normal((embedding.shape[0], 2)).astype(np.float32)
    path = np.zeros((embedding.shape[0], len(grid) + 1, 2), np.float32)
    where = {t: i for i, t in enumerate(grid)}
    T = teacher.schedule.num_timesteps
    for lo in range(0, embedding.shape[0], chunk):
        z = torch.from_numpy(embedding[lo:lo + chunk])
        eps = teacher_eps_fn(teacher, z)
        seen: dict[int, torch.Tensor] = {}

        def recording(x, t, eps=eps, seen=seen):
            level = int(t[0])
            if level in where:
                seen[level] = x.clone()
            return eps(x, t)

        x0 = ddim_sample(recording, torch.from_numpy(start[lo:lo + chunk]), teacher.schedule, T,
                         space=teacher.action_space)
        for t, i in where.items():
            path[lo:lo + chunk, i] = seen[t].numpy()
        path[lo:lo + chunk, -1] = x0.numpy()
    return start, path


@torch.no_grad()
def label_paired(teacher: TeacherPolicy, embedding: np.ndarray, start: np.ndarray, *, seed: int,
                 nfe: int = 100, chunk: int = 8192, sampler: str = "ddpm") -> np.ndarray:
    """Teacher actions (N, 2) whose reverse process starts at `start` (N, 2) (Algorithm 1, line 9).

    ``sampler="ddpm"``: the teacher as trained (fresh noise after every step, so the end depends
    only weakly on the start); ``"ddim"``: its probability-flow ODE (a deterministic map of the start).
    """
    rng = np.random.default_rng([seed, 13])
    out = np.zeros_like(start)
    for lo in range(0, embedding.shape[0], chunk):
        z = torch.from_numpy(embedding[lo:lo + chunk])
        noise = torch.from_numpy(rng.standard_normal((z.shape[0], nfe, 2)).astype(np.float32))
        noise[:, 0] = torch.from_numpy(start[lo:lo + chunk])
        sample = ddpm_sample if sampler == "ddpm" else ddim_sample
        out[lo:lo + chunk] = sample(teacher_eps_fn(teacher, z), noise, teacher.schedule, nfe,
                                    space=teacher.action_space).numpy()
    return out


def small(config: DataConfig) -> DataConfig:
    """The ``--quick`` data set: a handful of episodes per group."""
    return replace(config, episodes_per_group=4)
