"""A student network: the teacher's encoder plus one kind of head, and its few-step sampler.

Kinds (registry names) and what one action costs (NFE = head evaluations; the encoder runs once):

``bc_gaussian``     prior sample mean + L eps                          NFE 1, noise (B, 2)
``student_flow``    x_T ~ prior, then ``steps`` Euler steps of v_phi    NFE 1 + steps, noise (B, 2)
``rectified_flow``  x_1 = eps ~ N(0, I), then ``steps`` Euler steps     NFE steps, noise (B, 2)
``consistency``     ``steps``-step consistency chaining on the teacher's NFE steps, noise (B, steps, 2)
                    VP levels (``chain_levels``)

Flow time runs from t = 1 (the start sample) to t = 0 (the action): x_t = (1 - t) a + t x_1 and
v = a - x_1, so an Euler step is x <- x + v / steps. The consistency function lives on the
teacher's discrete levels (``policies.teacher.diffusion``): f(x, k) = c_skip(k) x / sqrt(abar_k)
+ c_out(k) F(x, k, s), with c_skip = 1 and c_out = 0 at the clean level -1 (EDM's
parametrisation in sigma_k = sqrt((1 - abar_k) / abar_k)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from policies.action_space import DEFAULT_ACTION_SPACE, check_action_space, project
from policies.nets import EncoderConfig, StateEncoder, StateTensors
from policies.students.heads import GaussianPrior, HeadConfig, TimeConditionedHead
from policies.teacher.diffusion import Schedule, ScheduleConfig

KINDS = ("bc_gaussian", "student_flow", "rectified_flow", "consistency")
#: The consistency model's data spread (EDM's sigma_data) in normalised action units.
SIGMA_DATA = 0.5


@dataclass(frozen=True, kw_only=True)
class StudentConfig:
    """What a student is: kind, the encoder it shares with its teacher, head widths, sampler steps."""

    kind: str
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    #: Flow Euler steps / consistency chaining steps (bc_gaussian: unused, 0).
    steps: int = 3
    #: Teacher levels of the consistency chain, descending (the first is the teacher's T-1).
    chain_levels: tuple[int, ...] = (99, 63, 31)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    action_space: str = DEFAULT_ACTION_SPACE

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"StudentConfig.kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind != "bc_gaussian" and self.steps < 1:
            raise ValueError(f"StudentConfig.steps must be >= 1 for {self.kind}, got {self.steps}")
        if self.head.embed_dim != self.encoder.embed_dim:
            raise ValueError(f"StudentConfig.head.embed_dim ({self.head.embed_dim}) must equal the encoder's "
                             f"embed_dim ({self.encoder.embed_dim})")
        if self.kind == "consistency":
            lv = self.chain_levels
            if len(lv) != self.steps or list(lv) != sorted(set(lv), reverse=True) or lv[0] != \
                    self.schedule.num_timesteps - 1 or lv[-1] < 0:
                raise ValueError(f"StudentConfig.chain_levels must be {self.steps} distinct descending levels "
                                 f"starting at {self.schedule.num_timesteps - 1}, got {lv}")
        check_action_space(self.action_space)

    @property
    def nfe(self) -> int:
        return {"bc_gaussian": 1, "student_flow": 1 + self.steps}.get(self.kind, self.steps)

    def noise_shape(self, batch: int) -> tuple[int, ...]:
        return (batch, self.steps, 2) if self.kind == "consistency" else (batch, 2)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "encoder": vars(self.encoder).copy(), "head": self.head.to_dict(),
                "steps": self.steps, "chain_levels": list(self.chain_levels), "schedule": vars(self.schedule).copy(),
                "action_space": self.action_space}

    @classmethod
    def from_dict(cls, d: dict) -> StudentConfig:
        return cls(kind=d["kind"], encoder=EncoderConfig(**d["encoder"]), head=HeadConfig.from_dict(d["head"]),
                   steps=int(d["steps"]), chain_levels=tuple(int(v) for v in d["chain_levels"]),
                   schedule=ScheduleConfig(**d["schedule"]), action_space=d["action_space"])


def consistency_scalings(schedule: Schedule, levels: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """(1/sqrt(abar), c_skip, c_out) at integer levels (B,), level -1 = the clean action."""
    ab = torch.where(levels >= 0, schedule.alpha_bar[levels.clamp_min(0)], torch.ones_like(levels, dtype=torch.float32))
    sigma2 = (1.0 - ab) / ab
    c_skip = SIGMA_DATA**2 / (sigma2 + SIGMA_DATA**2)
    c_out = sigma2.sqrt() * SIGMA_DATA / (sigma2 + SIGMA_DATA**2).sqrt()
    return ab.rsqrt(), c_skip, c_out


class Student(nn.Module):
    """Encoder + head(s) of one student kind; :meth:`sample` maps (state, noise) to actions (B, 2)."""

    def __init__(self, config: StudentConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = StateEncoder(config.encoder)
        self.prior = GaussianPrior(config.head) if config.kind in ("bc_gaussian", "student_flow") else None
        self.field = TimeConditionedHead(config.head) if config.kind != "bc_gaussian" else None
        self.schedule = Schedule(config.schedule)
        n = config.steps
        # Flow times of the Euler steps, 1, (n-1)/n, ..., 1/n, and the consistency levels: fixed, so their
        # time parts of the first layer are tabulated once (rebuilt after loading weights, see refresh()).
        self.register_buffer("flow_times", torch.arange(n, 0, -1, dtype=torch.float32) / max(n, 1), persistent=False)
        self.register_buffer("chain", torch.tensor(config.chain_levels, dtype=torch.long), persistent=False)
        self._table: torch.Tensor | None = None

    def refresh(self) -> None:
        """Drop the tabulated time parts (call after changing the weights)."""
        self._table = None

    def time_table(self) -> torch.Tensor:
        if self._table is None or torch.is_grad_enabled():
            t = self.flow_times if self.config.kind != "consistency" else self.level_time(self.chain)
            table = self.field.time_part(t)
            if torch.is_grad_enabled():
                return table
            self._table = table
        return self._table

    def level_time(self, levels: torch.Tensor) -> torch.Tensor:
        """Teacher level k -> the head's time input in [0, 1] ((k + 1) / T; the clean level -1 is 0)."""
        return (levels.to(torch.float32) + 1.0) / self.config.schedule.num_timesteps

    def consistency_fn(self, c: torch.Tensor, x: torch.Tensor, levels: torch.Tensor,
                       tp: torch.Tensor | None = None) -> torch.Tensor:
        """f(x, k): the clean action predicted from x at teacher levels k (B,), given the state part c."""
        inv_sqrt_ab, c_skip, c_out = consistency_scalings(self.schedule, levels)
        if tp is None:
            tp = self.field.time_part(self.level_time(levels))
        return c_skip[:, None] * inv_sqrt_ab[:, None] * x + c_out[:, None] * self.field.from_parts(c, x, tp)

    def sample_from_embedding(self, z: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Actions (B, 2) in the action domain for embeddings z (B, E) and noise of :meth:`noise_shape`."""
        kind, space = self.config.kind, self.config.action_space
        if kind == "consistency":
            return self._chain(z, noise)
        x = self.prior.sample(z, noise) if self.prior is not None else noise
        if kind == "bc_gaussian":
            return project(x, space)
        c = self.field.condition(z)
        table = self.time_table()
        n = self.config.steps
        for i in range(n):
            x = x + self.field.from_parts(c, x, table[i : i + 1]) / n
        return project(x, space)

    def _chain(self, z: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        c = self.field.condition(z)
        table = self.time_table()
        b = z.shape[0]
        x = noise[:, 0]
        a = None
        for i, level in enumerate(self.config.chain_levels):
            if i > 0:
                ab = float(self.schedule.alpha_bar_np[level])
                x = math.sqrt(ab) * a + math.sqrt(1.0 - ab) * noise[:, i]
            levels = torch.full((b,), level, dtype=torch.long)
            a = project(self.consistency_fn(c, x, levels, table[i : i + 1]), self.config.action_space)
        return a

    def sample(self, s: StateTensors, noise: torch.Tensor) -> torch.Tensor:
        return self.sample_from_embedding(self.encoder(s), noise)
