"""The teacher's networks: the noise-prediction actor (score network) and the twin critic.

Both act on normalised goal-frame actions ``x = v_goal / v_pref`` in the action domain of
``policies.action_space`` (the unit disk).
The actor encodes a state once (:meth:`Actor.encode`) and reuses the embedding for every
denoising step (:meth:`Actor.eps`); the time index follows ``policies.teacher.diffusion``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from policies.nets import EncoderConfig, StateEncoder, StateTensors, mlp
from policies.teacher.diffusion import ScheduleConfig


@dataclass(frozen=True, kw_only=True)
class TeacherConfig:
    """Architecture of the teacher: encoders, heads, time embedding and the DDPM schedule."""

    actor_encoder: EncoderConfig = field(default_factory=EncoderConfig)
    critic_encoder: EncoderConfig = field(default_factory=EncoderConfig)
    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    time_embed_dim: int = 32
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    #: LayerNorm after every hidden layer of the Q heads (bounds how far Q extrapolates off the data)
    critic_layernorm: bool = False

    def __post_init__(self) -> None:
        if self.time_embed_dim <= 0 or self.time_embed_dim % 2:
            raise ValueError(f"TeacherConfig.time_embed_dim must be a positive even number, got {self.time_embed_dim}")
        for name in ("actor_hidden", "critic_hidden"):
            sizes = getattr(self, name)
            if not sizes or any(h <= 0 for h in sizes):
                raise ValueError(f"TeacherConfig.{name} must be non-empty positive widths, got {sizes}")

    def to_dict(self) -> dict:
        return {
            "actor_encoder": vars(self.actor_encoder).copy(),
            "critic_encoder": vars(self.critic_encoder).copy(),
            "actor_hidden": list(self.actor_hidden),
            "critic_hidden": list(self.critic_hidden),
            "time_embed_dim": self.time_embed_dim,
            "schedule": vars(self.schedule).copy(),
            "critic_layernorm": self.critic_layernorm,
        }

    @classmethod
    def from_dict(cls, d: dict) -> TeacherConfig:
        return cls(
            actor_encoder=EncoderConfig(**d["actor_encoder"]),
            critic_encoder=EncoderConfig(**d["critic_encoder"]),
            actor_hidden=tuple(d["actor_hidden"]),
            critic_hidden=tuple(d["critic_hidden"]),
            time_embed_dim=int(d["time_embed_dim"]),
            schedule=ScheduleConfig(**d["schedule"]),
            critic_layernorm=bool(d.get("critic_layernorm", False)),
        )


def sinusoidal_embedding(t: torch.Tensor, dim: int, num_timesteps: int) -> torch.Tensor:
    """(B,) integer levels -> (B, dim) sin/cos features of t / T (periods from 1 to 1e-3 of the range)."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    arg = (t.to(torch.float32) / num_timesteps)[:, None] * freqs[None, :] * (2.0 * math.pi * 100.0)
    return torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1)


class Actor(nn.Module):
    """Noise prediction eps_theta(s, x_t, t): SARL encoder + time embedding + SiLU MLP head.

    The head's first layer is split into state, action and time parts so that a sampler pays for
    the state part once per decision (:meth:`condition`) and for the time part once per call
    (:meth:`time_table`); every denoising step then costs one small MLP on (B, 2) actions.
    """

    def __init__(self, config: TeacherConfig) -> None:
        super().__init__()
        self.config = config
        self.num_timesteps = config.schedule.num_timesteps
        self.encoder = StateEncoder(config.actor_encoder)
        self.time_mlp = mlp([config.time_embed_dim, 64, 64], nn.SiLU, last_activation=True)
        width = config.actor_hidden[0]
        self.in_state = nn.Linear(config.actor_encoder.embed_dim, width)
        self.in_action = nn.Linear(2, width, bias=False)
        self.in_time = nn.Linear(64, width, bias=False)
        self.head = nn.Sequential(nn.SiLU(), mlp([*config.actor_hidden, 2], nn.SiLU))
        self.register_buffer("levels", torch.arange(self.num_timesteps), persistent=False)

    def encode(self, s: StateTensors) -> torch.Tensor:
        """(B, embed_dim) state embedding."""
        return self.encoder(s)

    def condition(self, z: torch.Tensor) -> torch.Tensor:
        """State part of the head's first layer, (B, width): computed once per decision."""
        return self.in_state(z)

    def time_table(self) -> torch.Tensor:
        """Time part of the head's first layer for every level, (T, width)."""
        emb = sinusoidal_embedding(self.levels, self.config.time_embed_dim, self.num_timesteps)
        return self.in_time(self.time_mlp(emb))

    def eps_from(self, c: torch.Tensor, x: torch.Tensor, t: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
        """Predicted noise (B, 2) from condition c, noisy action x (B, 2), levels t (B,), time table."""
        return self.head(c + self.in_action(x) + table[t])

    def eps(self, z: torch.Tensor, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Predicted noise (B, 2) for embedding z (B, E), noisy action x (B, 2), levels t (B,) int64."""
        return self.eps_from(self.condition(z), x, t, self.time_table())

    def forward(self, s: StateTensors, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.eps(self.encode(s), x, t)


def q_head(sizes: list[int]) -> nn.Sequential:
    """Linear -> LayerNorm -> SiLU per hidden layer, then a linear output."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 2):
        layers += [nn.Linear(sizes[i], sizes[i + 1]), nn.LayerNorm(sizes[i + 1]), nn.SiLU()]
    layers.append(nn.Linear(sizes[-2], sizes[-1]))
    return nn.Sequential(*layers)


class TwinCritic(nn.Module):
    """Two Q heads on one shared SARL encoder: forward(s, a) -> (q1, q2), each (B,)."""

    def __init__(self, config: TeacherConfig) -> None:
        super().__init__()
        self.encoder = StateEncoder(config.critic_encoder)
        width = config.critic_encoder.embed_dim + 2
        head = q_head if config.critic_layernorm else (lambda sizes: mlp(sizes, nn.SiLU))
        self.q1 = head([width, *config.critic_hidden, 1])
        self.q2 = head([width, *config.critic_hidden, 1])

    def heads(self, z: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        za = torch.cat([z, a], dim=-1)
        return self.q1(za).squeeze(-1), self.q2(za).squeeze(-1)

    def forward(self, s: StateTensors, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.heads(self.encoder(s), a)
