"""Q-Score Matching losses: diffusion behaviour cloning, the QSM actor target and the TD3 critic.

QSM (Psenka et al., ICML 2024) regresses the score of the diffusion policy at the noisy action
onto grad_a Q. With the noise parametrisation (score = -eps / sqrt(1 - alpha_bar)) the reference
code minimises ``|| eps_theta(s, x_t, t) + M_q * grad_x Qbar(s, x_t) ||^2``: pushing eps_theta
against grad Q makes the reverse chain climb Q. Here the target keeps the denoising
(behaviour-cloning) term of the buffer action beside the Q-score and normalises the gradient by
its running RMS, so one coefficient works whatever the reward scale:

    eps_theta(s, x_t, t)  ->  eps - c * g,    g = grad_x Qbar(s, x_t) / RMS(|grad Qbar|)

with ``x_t = sqrt(alpha_bar) a + sqrt(1 - alpha_bar) eps`` and a from the replay buffer.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from policies.action_space import DEFAULT_ACTION_SPACE, project
from policies.nets import StateTensors
from policies.teacher.diffusion import Schedule, ddim_sample
from policies.teacher.model import Actor, TwinCritic


class RunningRMS:
    """Exponential moving RMS of the norm of row vectors (one scalar), with bias correction."""

    def __init__(self, decay: float = 0.99) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"RunningRMS decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.mean_square = 0.0
        self.count = 0

    def update(self, x: torch.Tensor) -> float:
        """Fold the mean squared norm of the rows of `x` (B, D) in and return the current RMS norm."""
        self.mean_square = self.decay * self.mean_square + (1.0 - self.decay) * float(x.pow(2).sum(-1).mean())
        self.count += 1
        return self.value

    @property
    def value(self) -> float:
        if self.count == 0:
            return 1.0
        corrected = self.mean_square / (1.0 - self.decay**self.count)
        return max(corrected, 1e-12) ** 0.5

    def state_dict(self) -> dict:
        return {"decay": self.decay, "mean_square": self.mean_square, "count": self.count}

    def load_state_dict(self, d: dict) -> None:
        self.decay, self.mean_square, self.count = float(d["decay"]), float(d["mean_square"]), int(d["count"])


def _noisy(schedule: Schedule, action: torch.Tensor, generator: torch.Generator):
    b = action.shape[0]
    t = torch.randint(0, schedule.num_timesteps, (b,), generator=generator, device=action.device)
    eps = torch.randn(action.shape, generator=generator, device=action.device)
    return schedule.add_noise(action, eps, t), eps, t


def bc_loss(
    actor: Actor, schedule: Schedule, s: StateTensors, action: torch.Tensor, generator: torch.Generator
) -> torch.Tensor:
    """Denoising (diffusion behaviour-cloning) loss of normalised actions (B, 2)."""
    x_t, eps, t = _noisy(schedule, action, generator)
    return F.mse_loss(actor(s, x_t, t), eps)


def q_gradient(critic: TwinCritic, s: StateTensors, x: torch.Tensor) -> torch.Tensor:
    """grad_x of the mean of the two Q heads at actions x (B, 2); critic parameters get no grad."""
    with torch.no_grad():
        z = critic.encoder(s)
    x = x.detach().requires_grad_(True)
    q1, q2 = critic.heads(z, x)
    (grad,) = torch.autograd.grad((0.5 * (q1 + q2)).sum(), x)
    return grad


@dataclass(frozen=True)
class ActorLossInfo:
    loss: float
    grad_rms: float
    target_shift: float


def qsm_actor_loss(
    actor: Actor,
    critic: TwinCritic,
    schedule: Schedule,
    s: StateTensors,
    action: torch.Tensor,
    rms: RunningRMS,
    *,
    q_coef: float,
    bc_coef: float,
    generator: torch.Generator,
) -> tuple[torch.Tensor, ActorLossInfo]:
    """QSM loss with the BC term: regress eps_theta onto bc_coef * eps - q_coef * grad Q / RMS.

    bc_coef 1 is the prototype's recipe; bc_coef 0 gives the pure QSM target of the reference
    code (with M_q = q_coef / RMS).
    """
    x_t, eps, t = _noisy(schedule, action, generator)
    grad = q_gradient(critic, s, x_t)
    scale = rms.update(grad)
    target = bc_coef * eps - q_coef * grad / scale
    loss = F.mse_loss(actor(s, x_t, t), target)
    shift = float((q_coef * grad / scale).norm(dim=-1).mean())
    info = ActorLossInfo(loss=loss.item(), grad_rms=scale, target_shift=shift)
    return loss, info


@torch.no_grad()
def next_actions(
    actor: Actor,
    schedule: Schedule,
    s: StateTensors,
    *,
    num_steps: int,
    noise_std: float,
    noise_clip: float,
    generator: torch.Generator,
    space: str = DEFAULT_ACTION_SPACE,
) -> torch.Tensor:
    """Target-policy actions for the critic: k-step DDIM sample + clipped Gaussian (TD3 smoothing),
    projected onto the action domain."""
    b = s.batch_size
    start = torch.randn((b, 2), generator=generator)
    c = actor.condition(actor.encode(s))
    table = actor.time_table()
    a = ddim_sample(lambda x, t: actor.eps_from(c, x, t, table), start, schedule, num_steps, space=space)
    smooth = (torch.randn((b, 2), generator=generator) * noise_std).clamp(-noise_clip, noise_clip)
    return project(a + smooth, space)


def critic_loss(
    critic: TwinCritic,
    target_critic: TwinCritic,
    s: StateTensors,
    action: torch.Tensor,
    ret: torch.Tensor,
    discount: torch.Tensor,
    next_s: StateTensors,
    next_action: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """TD3 clipped double-Q loss on n-step transitions.

    ret (B,): discounted n-step reward sum; discount (B,): gamma^n, 0 where the episode terminated
    (collision or goal) inside the n steps; a timeout keeps its bootstrap. Returns (loss, q1).
    """
    with torch.no_grad():
        tq1, tq2 = target_critic(next_s, next_action)
        y = ret + discount * torch.minimum(tq1, tq2)
    q1, q2 = critic(s, action)
    return F.mse_loss(q1, y) + F.mse_loss(q2, y), q1.detach()


@torch.no_grad()
def soft_update(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
    """Polyak averaging target <- (1 - tau) target + tau source."""
    for tp, sp in zip(target.parameters(), source.parameters(), strict=True):
        tp.lerp_(sp, tau)
