"""DDPM noise schedule and the two samplers (DDPM ancestral, DDIM eta=0) with one time convention.

Time convention (shared by training and every sampler, tested in tests/policies):

* The diffusion index ``t`` is an integer in ``[0, T-1]``. ``alpha_bar[t] = prod_{i<=t} (1 - beta[i])``
  and the forward process is ``x_t = sqrt(alpha_bar[t]) * a + sqrt(1 - alpha_bar[t]) * eps``.
  The clean action ``a`` is "level -1" with ``alpha_bar = 1``.
* The noise network is called as ``eps_fn(x_t, t)`` with ``t`` a (B,) int64 tensor of that index.
* A k-step sampler visits ``t_0 = T-1 > t_1 > ... > t_{k-1} = 0`` (:func:`sampling_timesteps`) and
  then jumps to level -1; each visit is one network evaluation, so NFE = k. With k = T it is the
  plain T-step chain of the QSM/IDQL reference code.
* Actions are goal-frame velocities divided by v_pref; both samplers project the running sample
  onto the action domain after every step (``policies.action_space.project``: the unit disk by
  default, or the legacy box, as the QSM reference code clips).

Noise layout of both samplers: ``noise`` has shape (B, k, 2); ``noise[:, 0]`` is the starting
sample x_{T-1}, ``noise[:, i]`` (i >= 1) the fresh Gaussian that DDPM adds after its step i-1
(DDIM reads only ``noise[:, 0]``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from policies.action_space import DEFAULT_ACTION_SPACE, project

EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def vp_betas(num_timesteps: int, beta_min: float = 0.1, beta_max: float = 10.0) -> np.ndarray:
    """Discretised variance-preserving SDE betas (IDQL / Diffusion-QL, the schedule QSM builds on)."""
    t = np.arange(1, num_timesteps + 1, dtype=np.float64)
    n = float(num_timesteps)
    alpha = np.exp(-beta_min / n - 0.5 * (beta_max - beta_min) * (2.0 * t - 1.0) / n**2)
    return 1.0 - alpha


@dataclass(frozen=True, kw_only=True)
class ScheduleConfig:
    """DDPM schedule: ``num_timesteps`` T and the VP-SDE beta range."""

    num_timesteps: int = 100
    beta_min: float = 0.1
    beta_max: float = 10.0

    def __post_init__(self) -> None:
        if self.num_timesteps < 2:
            raise ValueError(f"ScheduleConfig.num_timesteps must be >= 2, got {self.num_timesteps}")
        if not 0.0 < self.beta_min < self.beta_max:
            raise ValueError(
                f"ScheduleConfig needs 0 < beta_min < beta_max, got {self.beta_min}, {self.beta_max}"
            )


class Schedule:
    """Tensors of a DDPM schedule (float32, on `device`) and the forward-noising map."""

    def __init__(self, config: ScheduleConfig, device: torch.device | str = "cpu") -> None:
        self.config = config
        self.num_timesteps = config.num_timesteps
        betas = vp_betas(config.num_timesteps, config.beta_min, config.beta_max)
        alpha_bar = np.cumprod(1.0 - betas)
        self.betas_np = betas
        self.alpha_bar_np = alpha_bar
        self.alpha_bar = torch.tensor(alpha_bar, dtype=torch.float32, device=device)

    def alpha_bar_at(self, t: int) -> float:
        """alpha_bar at integer level t, with level -1 (the clean action) = 1."""
        return 1.0 if t < 0 else float(self.alpha_bar_np[t])

    def add_noise(self, action: torch.Tensor, eps: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """x_t = sqrt(alpha_bar[t]) a + sqrt(1 - alpha_bar[t]) eps, for (B, 2) tensors and (B,) t."""
        ab = self.alpha_bar[t][:, None]
        return ab.sqrt() * action + (1.0 - ab).sqrt() * eps


def sampling_timesteps(num_steps: int, num_timesteps: int) -> list[int]:
    """The k distinct levels a k-step sampler visits, descending from T-1 to 0 (evenly spaced)."""
    if not 1 <= num_steps <= num_timesteps:
        raise ValueError(f"num_steps must be in [1, {num_timesteps}], got {num_steps}")
    if num_steps == 1:
        return [num_timesteps - 1]
    levels = np.round(np.linspace(num_timesteps - 1, 0, num_steps)).astype(int)
    return [int(v) for v in levels]


def _check_noise(noise: torch.Tensor, num_steps: int) -> None:
    if noise.ndim != 3 or noise.shape[1] < 1 or noise.shape[2] != 2:
        raise ValueError(f"noise must have shape (B, {num_steps}, 2), got {tuple(noise.shape)}")


@torch.no_grad()
def ddpm_sample(
    eps_fn: EpsFn,
    noise: torch.Tensor,
    schedule: Schedule,
    num_steps: int,
    *,
    space: str = DEFAULT_ACTION_SPACE,
    variance: str = "large",
) -> torch.Tensor:
    """Ancestral DDPM sampling with `num_steps` network calls over a sub-sampled schedule.

    noise: (B, num_steps, 2) (see the module docstring). variance "large" uses sigma^2 = beta_eff
    (the QSM/IDQL reference), "small" the posterior variance. Returns (B, 2) in the action domain
    of `space`.
    """
    _check_noise(noise, num_steps)
    if noise.shape[1] != num_steps:
        raise ValueError(f"DDPM with {num_steps} steps needs noise (B, {num_steps}, 2), got {tuple(noise.shape)}")
    if variance not in ("large", "small"):
        raise ValueError(f"variance must be 'large' or 'small', got {variance!r}")
    levels = sampling_timesteps(num_steps, schedule.num_timesteps)
    x = noise[:, 0]
    batch = x.shape[0]
    for i, t in enumerate(levels):
        s = levels[i + 1] if i + 1 < len(levels) else -1
        ab_t, ab_s = schedule.alpha_bar_at(t), schedule.alpha_bar_at(s)
        alpha_eff = ab_t / ab_s
        beta_eff = 1.0 - alpha_eff
        eps = eps_fn(x, torch.full((batch,), t, dtype=torch.long, device=x.device))
        x = (x - (beta_eff / np.sqrt(1.0 - ab_t)) * eps) / np.sqrt(alpha_eff)
        if s >= 0:
            var = beta_eff if variance == "large" else beta_eff * (1.0 - ab_s) / (1.0 - ab_t)
            x = x + np.sqrt(var) * noise[:, i + 1]
        x = project(x, space)
    return x


@torch.no_grad()
def ddim_sample(
    eps_fn: EpsFn,
    noise: torch.Tensor,
    schedule: Schedule,
    num_steps: int,
    *,
    space: str = DEFAULT_ACTION_SPACE,
) -> torch.Tensor:
    """Deterministic DDIM (eta = 0, the probability-flow ODE) with `num_steps` network calls.

    noise: (B, 2) or (B, k, 2) of which only [:, 0] (the start x_{T-1}) is read. Returns (B, 2).
    """
    x = noise if noise.ndim == 2 else noise[:, 0]
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"noise must have shape (B, 2) or (B, k, 2), got {tuple(noise.shape)}")
    levels = sampling_timesteps(num_steps, schedule.num_timesteps)
    batch = x.shape[0]
    for i, t in enumerate(levels):
        s = levels[i + 1] if i + 1 < len(levels) else -1
        ab_t, ab_s = schedule.alpha_bar_at(t), schedule.alpha_bar_at(s)
        eps = eps_fn(x, torch.full((batch,), t, dtype=torch.long, device=x.device))
        x0 = (x - np.sqrt(1.0 - ab_t) * eps) / np.sqrt(ab_t)
        x = np.sqrt(ab_s) * x0 + np.sqrt(1.0 - ab_s) * eps
        x = project(x, space)
    return x
