"""The students' networks on a state embedding: Gaussian prior, velocity field, consistency function.

All act on normalised goal-frame actions (the teacher's action domain, ``policies.action_space``)
and on a state embedding ``z`` (B, E) from the teacher's encoder. Each head splits its first layer
into a state part (computed once per decision, :meth:`condition`) and per-step parts, like the
teacher's actor, so a k-step sampler pays for the state once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from policies.nets import mlp
from twin.validation import require_choice, require_int, require_positive

#: log(2 pi), for the Gaussian log-density.
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True, kw_only=True)
class HeadConfig:
    """Widths of a student head. ``covariance`` applies to the prior: "full" (Cholesky) or "diag"."""

    embed_dim: int = 128
    hidden: tuple[int, ...] = (256, 256)
    time_embed_dim: int = 16
    covariance: str = "full"
    #: Lower bound of the prior's standard deviations (keeps the NLL finite on on-the-rim actions).
    min_std: float = 1e-3

    def __post_init__(self) -> None:
        require_int(self, "embed_dim", minimum=1)
        if not self.hidden or any(h <= 0 for h in self.hidden):
            raise ValueError(f"HeadConfig.hidden must be non-empty positive widths, got {self.hidden}")
        if self.time_embed_dim <= 0 or self.time_embed_dim % 2:
            raise ValueError(f"HeadConfig.time_embed_dim must be a positive even number, got {self.time_embed_dim}")
        require_choice(self, "covariance", ("full", "diag"))
        require_positive(self, "min_std")

    def to_dict(self) -> dict:
        return {"embed_dim": self.embed_dim, "hidden": list(self.hidden), "time_embed_dim": self.time_embed_dim,
                "covariance": self.covariance, "min_std": self.min_std}

    @classmethod
    def from_dict(cls, d: dict) -> HeadConfig:
        return cls(embed_dim=int(d["embed_dim"]), hidden=tuple(int(h) for h in d["hidden"]),
                   time_embed_dim=int(d["time_embed_dim"]), covariance=str(d["covariance"]),
                   min_std=float(d["min_std"]))


class GaussianPrior(nn.Module):
    """p_psi(a | s) = N(mu(z), L(z) L(z)^T) with L lower triangular (full) or diagonal (diag)."""

    def __init__(self, config: HeadConfig) -> None:
        super().__init__()
        self.config = config
        out = 5 if config.covariance == "full" else 4  # mean (2), log-diagonal (2), [off-diagonal (1)]
        self.net = mlp([config.embed_dim, *config.hidden, out], nn.SiLU)

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(mean (B, 2), diagonal of L (B, 2) > 0, off-diagonal L[1, 0] (B,)) for embeddings z."""
        h = self.net(z)
        diag = nn.functional.softplus(h[:, 2:4]) + self.config.min_std
        off = h[:, 4] if self.config.covariance == "full" else torch.zeros_like(h[:, 0])
        return h[:, 0:2], diag, off

    def nll(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """-log p(a | s) per row (B,), nats."""
        mean, diag, off = self(z)
        r = a - mean
        # Solve L u = r by forward substitution (2x2 lower triangular).
        u0 = r[:, 0] / diag[:, 0]
        u1 = (r[:, 1] - off * u0) / diag[:, 1]
        return 0.5 * (u0 * u0 + u1 * u1) + torch.log(diag).sum(dim=1) + _LOG_2PI

    def sample(self, z: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """mean + L eps for standard normal eps (B, 2)."""
        mean, diag, off = self(z)
        return torch.stack([mean[:, 0] + diag[:, 0] * eps[:, 0],
                            mean[:, 1] + off * eps[:, 0] + diag[:, 1] * eps[:, 1]], dim=1)


def time_features(t: torch.Tensor, dim: int) -> torch.Tensor:
    """(B,) times in [0, 1] -> (B, dim) sin/cos features, periods from 4 down to 1/25 of the range."""
    half = dim // 2
    freqs = torch.exp(math.log(100.0) * torch.arange(half, dtype=torch.float32, device=t.device) / max(half - 1, 1))
    arg = t.to(torch.float32)[:, None] * freqs[None, :] * (0.5 * math.pi)
    return torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1)


class TimeConditionedHead(nn.Module):
    """g(x, t, z) -> (B, 2): first layer split into state, action and time parts, then a SiLU MLP.

    Used as the velocity field v_phi(x_t, t, s) of the flows and as the consistency function's
    network. ``t`` is a float in [0, 1] (1 = the start of sampling).
    """

    def __init__(self, config: HeadConfig) -> None:
        super().__init__()
        self.config = config
        width = config.hidden[0]
        self.in_state = nn.Linear(config.embed_dim, width)
        self.in_action = nn.Linear(2, width, bias=False)
        self.in_time = nn.Linear(config.time_embed_dim, width, bias=False)
        self.head = nn.Sequential(nn.SiLU(), mlp([*config.hidden, 2], nn.SiLU))

    def condition(self, z: torch.Tensor) -> torch.Tensor:
        """State part of the first layer (B, width): once per decision."""
        return self.in_state(z)

    def time_part(self, t: torch.Tensor) -> torch.Tensor:
        """Time part of the first layer (B, width) (or (K, width) for a table of K times)."""
        return self.in_time(time_features(t, self.config.time_embed_dim))

    def from_parts(self, c: torch.Tensor, x: torch.Tensor, tp: torch.Tensor) -> torch.Tensor:
        """Output (B, 2) from the state part c, the action x (B, 2) and the time part tp (B or 1, width)."""
        return self.head(c + self.in_action(x) + tp)

    def forward(self, z: torch.Tensor, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.from_parts(self.condition(z), x, self.time_part(t))
