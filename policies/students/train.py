"""Training loops of the students' heads on a precomputed distillation data set (the encoder stays frozen).

One loop (:func:`fit`) serves every head: a loss on a random mini-batch of rows, Adam with a cosine
learning-rate decay, a validation loss on the held-out rows every ``log_every`` iterations
(metrics CSV), an optional callback (e.g. a fixed-seed evaluation) every ``eval_every``, and the
training engineer's resumable run folder (``policies.training.run``: weights, optimiser, RNG,
iteration; safetensors + JSON, no pickles).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from policies.students.model import Student
from twin.validation import require_int

Batch = dict[str, torch.Tensor]
LossFn = Callable[[Student, Batch, torch.Generator], torch.Tensor]


@dataclass(frozen=True, kw_only=True)
class FitConfig:
    """Iterations, batch, learning rate (cosine-decayed to ``lr_final``) and logging cadence."""

    iterations: int = 20_000
    batch_size: int = 512
    lr: float = 1e-3
    lr_final: float = 1e-5
    log_every: int = 500
    eval_every: int = 0
    save_every: int = 2_000
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("iterations", "batch_size", "log_every", "save_every"):
            require_int(self, name, minimum=1)
        require_int(self, "eval_every", minimum=0)
        if not 0 < self.lr_final <= self.lr:
            raise ValueError(f"FitConfig needs 0 < lr_final <= lr, got {self.lr_final}, {self.lr}")


# ---------------------------------------------------------------------------------------- losses
def prior_loss(model: Student, b: Batch, gen: torch.Generator) -> torch.Tensor:
    """Mean -log p_psi(a | s) of the teacher's actions."""
    return model.prior.nll(b["embedding"], b["action"]).mean()


def flow_loss(start_key: str, end_key: str) -> LossFn:
    """Flow matching on (start, end) pairs: x_t = (1 - t) end + t start, target end - start."""

    def loss(model: Student, b: Batch, gen: torch.Generator) -> torch.Tensor:
        x1, a = b[start_key], b[end_key]
        t = torch.rand(x1.shape[0], generator=gen)
        xt = (1.0 - t[:, None]) * a + t[:, None] * x1
        v = model.field(b["embedding"], xt, t)
        return ((v - (a - x1)) ** 2).sum(dim=1).mean()

    return loss


class ConsistencyLoss:
    """Consistency distillation along the teacher's stored ODE path: f(x_n, k_n) -> EMA f(x_{n+1}, k_{n+1}).

    ``path[:, n]`` is the teacher's probability-flow ODE at level ``grid[n]`` and ``path[:, -1]`` the
    clean end (level -1, where f is the identity), so the targets need no teacher call.
    """

    def __init__(self, model: Student, grid: tuple[int, ...], ema: float = 0.995) -> None:
        self.levels = torch.tensor([*grid, -1], dtype=torch.long)
        self.target = copy.deepcopy(model.field).requires_grad_(False)
        self.ema = ema

    def __call__(self, model: Student, b: Batch, gen: torch.Generator) -> torch.Tensor:
        path, z = b["ode_path"], b["embedding"]
        bsz = z.shape[0]
        n = torch.randint(0, self.levels.numel() - 1, (bsz,), generator=gen)
        rows = torch.arange(bsz)
        x_n, x_next = path[rows, n], path[rows, n + 1]
        k_n, k_next = self.levels[n], self.levels[n + 1]
        pred = model.consistency_fn(model.field.condition(z), x_n, k_n)
        with torch.no_grad():
            online = model.field
            model.field = self.target
            try:
                target = model.consistency_fn(self.target.condition(z), x_next, k_next)
            finally:
                model.field = online
        return ((pred - target) ** 2).sum(dim=1).mean()

    @torch.no_grad()
    def after_step(self, model: Student) -> None:
        for p_t, p in zip(self.target.parameters(), model.field.parameters(), strict=True):
            p_t.lerp_(p, 1.0 - self.ema)


# ------------------------------------------------------------------------------------------ loop
def _lr(config: FitConfig, it: int) -> float:
    frac = min(it / config.iterations, 1.0)
    return config.lr_final + 0.5 * (config.lr - config.lr_final) * (1.0 + math.cos(math.pi * frac))


def fit(model: Student, module: nn.Module, loss_fn: LossFn, train: Batch, val: Batch, config: FitConfig, *,
        run_dir: Path, on_eval: Callable[[int], dict] | None = None, progress: Callable[[int], None] | None = None,
        after_step: Callable[[Student], None] | None = None, command: str = "") -> list[dict]:
    """Train `module` (a part of `model`) on `loss_fn` in the run folder `run_dir`, resuming its last save.

    The folder is a ``policies.training.run.RunFolder`` (pickle-free resume state, metrics log cut
    back to the save on resume, wall clock across segments, a resume with another student config
    or fit config refused). Returns the metric rows (also in ``run_dir/metrics.csv``).
    """
    from policies.training.run import RunFolder

    run = RunFolder(run_dir, command=command, fingerprint={"student": model.config.to_dict(),
                                                           "fit": dict(vars(config))}, tensorboard=False)
    log = run.log("metrics", step_key="iteration")
    params = [p for p in module.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=config.lr)
    gen = torch.Generator().manual_seed(config.seed)
    np_rng = np.random.default_rng(config.seed)
    target = getattr(loss_fn, "target", None)
    it = 0
    loaded = run.load()
    if loaded is not None:
        state, meta = loaded
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        gen.set_state(state["rng_torch"])
        if target is not None:
            target.load_state_dict(state["target"])
        np_rng.bit_generator.state = meta["rng_numpy"]
        it = int(meta["iteration"])
    run.start(step=it)
    n = next(iter(train.values())).shape[0]
    module.train()
    while it < config.iterations:
        idx = torch.from_numpy(np_rng.integers(0, n, config.batch_size))
        batch = {k: v[idx] for k, v in train.items()}
        for g in opt.param_groups:
            g["lr"] = _lr(config, it)
        loss = loss_fn(model, batch, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if after_step is not None:
            after_step(model)
        it += 1
        if progress is not None:
            progress(it)
        last = it == config.iterations
        if it % config.log_every == 0 or last:
            model.refresh()
            with torch.no_grad():
                size = next(iter(val.values())).shape[0]
                vloss = float(np.mean([float(loss_fn(model, {k: v[lo:lo + 4096] for k, v in val.items()},
                                                     torch.Generator().manual_seed(1)))
                                       for lo in range(0, size, 4096)]))
            row = {"iteration": it, "train_loss": float(loss.detach()), "val_loss": vloss,
                   "lr": _lr(config, it), "wall_s": round(run.minutes() * 60.0, 2)}
            if on_eval is not None and config.eval_every and (it % config.eval_every == 0 or last):
                model.eval()
                row.update(on_eval(it))
                model.train()
            log.append(row)
        if it % config.save_every == 0 and not last:
            state = {"model": model.state_dict(), "optimizer": opt.state_dict(), "rng_torch": gen.get_state()}
            if target is not None:
                state["target"] = target.state_dict()
            run.save(state, {"iteration": it, "rng_numpy": np_rng.bit_generator.state})
    model.eval()
    model.refresh()
    return [{k: _number(v) for k, v in r.items()} for r in log.rows()]


def _number(v: str) -> float | str:
    try:
        return float(v) if v != "" else ""
    except ValueError:
        return v
