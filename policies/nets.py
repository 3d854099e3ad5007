"""Networks shared by the learned policies: the SARL-style state encoder and small MLP heads.

The encoder turns a batched ``NavState`` (robot-centric, goal-aligned frame) into one embedding
per scene. Each human is described by CrowdNav's 13-wide rotated joint state; humans are pooled
with SARL's attention (score from the human's embedding and the crowd mean), masked so that a
padded slot never contributes and a scene without humans pools to zeros. The number of humans
may differ between training (5) and evaluation (up to 30): nothing in the encoder depends on H.

Inputs are built by :func:`state_tensors` and scaled by fixed constants (:data:`FEATURE_SCALE`),
which travel with every checkpoint as part of the policy's normalisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from twin.contracts import NavState
from twin.validation import require_int

#: Width of the per-human joint feature vector of :func:`joint_features` (CrowdNav/SARL layout).
JOINT_FEATURES = 13
#: Width of the robot-only feature vector of :func:`robot_features`.
ROBOT_FEATURES = 6


def robot_features(state: NavState) -> np.ndarray:
    """(B, 6) float32: [goal_dist, v_pref, robot_vel_x, robot_vel_y, robot_radius, theta=0]."""
    return np.concatenate(
        [
            state.goal_dist[:, None], state.v_pref[:, None], state.robot_vel,
            state.robot_radius[:, None], np.zeros_like(state.goal_dist)[:, None],
        ],
        axis=1,
    ).astype(np.float32)


def joint_features(state: NavState) -> np.ndarray:
    """(B, H, 13) float32, CrowdNav's rotated joint state per human.

    [goal_dist, v_pref, theta, robot_radius, robot_vx, robot_vy, px, py, vx, vy, human_radius,
    distance robot-human, radius sum]; padded slots are zero.
    """
    b, h = state.batch_size, state.max_humans
    rob = np.broadcast_to(
        np.stack(
            [state.goal_dist, state.v_pref, np.zeros_like(state.goal_dist), state.robot_radius,
             state.robot_vel[:, 0], state.robot_vel[:, 1]],
            axis=1,
        )[:, None, :],
        (b, h, 6),
    )
    da = np.linalg.norm(state.human_pos, axis=-1)
    hum = np.concatenate(
        [state.human_pos, state.human_vel, state.human_radius[..., None], da[..., None],
         (state.human_radius + state.robot_radius[:, None])[..., None]],
        axis=-1,
    )
    out = np.concatenate([rob, hum], axis=-1).astype(np.float32)
    out[~state.human_mask] = 0.0
    return out

#: Per-feature divisors of the joint state (CrowdNav layout, see :func:`joint_features`):
#: lengths by 4 m (the circle radius), speeds by 1 m/s, radii by 0.3 m.
FEATURE_SCALE: tuple[float, ...] = (
    4.0, 1.0, 1.0, 0.3, 1.0, 1.0,  # goal_dist, v_pref, theta, robot_radius, robot_vx, robot_vy
    4.0, 4.0, 1.0, 1.0, 0.3, 4.0, 0.6,  # px, py, vx, vy, human_radius, distance, radius sum
)

#: Divisors of :func:`robot_features`: goal_dist, v_pref, robot_vx, robot_vy, robot_radius, theta.
ROBOT_SCALE: tuple[float, ...] = (4.0, 1.0, 1.0, 1.0, 0.3, 1.0)


@dataclass(frozen=True, kw_only=True)
class StateTensors:
    """The policy input as tensors: robot (B, 6), humans (B, H, 5) = [px, py, vx, vy, r], mask (B, H)."""

    robot: torch.Tensor
    humans: torch.Tensor
    mask: torch.Tensor

    @property
    def batch_size(self) -> int:
        return int(self.robot.shape[0])

    def index(self, idx: torch.Tensor) -> StateTensors:
        return StateTensors(robot=self.robot[idx], humans=self.humans[idx], mask=self.mask[idx])

    def to(self, device: torch.device | str) -> StateTensors:
        return StateTensors(robot=self.robot.to(device), humans=self.humans.to(device), mask=self.mask.to(device))


def state_arrays(state: NavState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compact numpy form of `state`: robot (B, 6) f32, humans (B, H, 5) f32, mask (B, H) bool."""
    humans = np.concatenate([state.human_pos, state.human_vel, state.human_radius[..., None]], axis=-1)
    humans = humans.astype(np.float32)
    humans[~state.human_mask] = 0.0
    return robot_features(state), humans, state.human_mask.astype(bool)


def state_tensors(state: NavState, device: torch.device | str = "cpu") -> StateTensors:
    """`state` as :class:`StateTensors` on `device` (copies, never views of the caller's arrays)."""
    robot, humans, mask = state_arrays(state)
    return StateTensors(
        robot=torch.tensor(robot, device=device),
        humans=torch.tensor(humans, device=device),
        mask=torch.tensor(mask, device=device),
    )


def joint_state(s: StateTensors) -> torch.Tensor:
    """(B, H, 13) CrowdNav joint state, identical to :func:`joint_features` (padded slots zero)."""
    b, h = s.humans.shape[0], s.humans.shape[1]
    rob = s.robot
    rob_j = torch.stack([rob[:, 0], rob[:, 1], rob[:, 5], rob[:, 4], rob[:, 2], rob[:, 3]], dim=1)
    dist = torch.linalg.vector_norm(s.humans[..., 0:2], dim=-1, keepdim=True)
    rsum = s.humans[..., 4:5] + rob[:, None, 4:5]
    out = torch.cat([rob_j[:, None, :].expand(b, h, 6), s.humans, dist, rsum], dim=-1)
    return out * s.mask[..., None].to(out.dtype)


def mlp(sizes: list[int], activation: type[nn.Module], *, last_activation: bool = False) -> nn.Sequential:
    """Linear layers of `sizes` with `activation` between them (and after the last if asked)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_activation:
            layers.append(activation())
    return nn.Sequential(*layers)


@dataclass(frozen=True, kw_only=True)
class EncoderConfig:
    """Widths of the SARL-style encoder. ``embed_dim`` is the width of the output embedding."""

    human_hidden: int = 64
    attention_hidden: int = 64
    feature_dim: int = 64
    embed_dim: int = 128

    def __post_init__(self) -> None:
        for name in ("human_hidden", "attention_hidden", "feature_dim", "embed_dim"):
            require_int(self, name, minimum=1)


class StateEncoder(nn.Module):
    """SARL attention pooling over a variable number of masked humans, then the robot state.

    forward(StateTensors) -> (B, embed_dim). ReLU throughout (cheap on CPU).
    """

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.register_buffer("scale", torch.tensor(FEATURE_SCALE, dtype=torch.float32), persistent=False)
        robot_scale = torch.tensor(ROBOT_SCALE, dtype=torch.float32)
        self.register_buffer("robot_scale", robot_scale, persistent=False)
        self.human = mlp([JOINT_FEATURES, c.human_hidden, c.human_hidden], nn.ReLU, last_activation=True)
        self.feature = mlp([c.human_hidden, c.feature_dim], nn.ReLU, last_activation=True)
        self.attention = mlp([2 * c.human_hidden, c.attention_hidden, 1], nn.ReLU)
        self.out = mlp([c.feature_dim + ROBOT_FEATURES, c.embed_dim], nn.ReLU, last_activation=True)

    def forward(self, s: StateTensors) -> torch.Tensor:
        mask = s.mask
        maskf = mask.to(s.robot.dtype)[..., None]  # (B, H, 1)
        x = joint_state(s) / self.scale
        e = self.human(x)  # (B, H, hidden)
        count = maskf.sum(dim=1).clamp_min(1.0)
        mean = (e * maskf).sum(dim=1) / count  # crowd mean over real humans only
        score = self.attention(torch.cat([e, mean[:, None, :].expand_as(e)], dim=-1)).squeeze(-1)
        score = score.masked_fill(~mask, float("-inf"))
        # A scene without humans would give softmax(-inf...) = nan: zero those weights instead.
        any_human = mask.any(dim=1, keepdim=True)
        weight = torch.softmax(torch.where(any_human, score, torch.zeros_like(score)), dim=1)
        weight = weight * mask.to(weight.dtype)
        pooled = (weight[..., None] * self.feature(e)).sum(dim=1)
        return self.out(torch.cat([pooled, s.robot / self.robot_scale], dim=-1))
