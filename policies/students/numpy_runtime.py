"""A NumPy forward pass of a trained student for batch-1 control loops (no torch call per action).

At batch 1 a torch operator costs a few microseconds of dispatch for a few nanoseconds of
arithmetic, and a student action is ~60 of them. This module runs the same math as
``Student.sample`` (encoder, prior, Euler steps or consistency chain, projection) on float32
NumPy arrays with the weights extracted once; ``tests/policies/students`` checks it against the
torch path within 1e-5. ``StudentPolicy(runtime="numpy")`` uses it.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from policies.nets import FEATURE_SCALE, ROBOT_SCALE
from policies.students.model import Student, consistency_scalings

_ROBOT_JOINT = np.array([0, 1, 5, 4, 2, 3])


def _silu(x: np.ndarray) -> np.ndarray:
    return x / (1.0 + np.exp(-x))


def _linears(seq: torch.nn.Module) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W^T, b) float32 of every Linear in a Sequential, in order."""
    out = []
    for m in seq.modules():
        if isinstance(m, torch.nn.Linear):
            w = np.ascontiguousarray(m.weight.detach().numpy().T, dtype=np.float32)
            b = m.bias.detach().numpy().astype(np.float32) if m.bias is not None else np.zeros(w.shape[1], np.float32)
            out.append((w, b))
    return out


class NumpyStudent:
    """``sample(robot (B, 6), humans (B, H, 5), mask (B, H), noise) -> actions (B, 2)``, all float32 NumPy."""

    def __init__(self, model: Student) -> None:
        model = model.eval()
        self.kind = model.config.kind
        self.steps = model.config.steps
        enc = model.encoder
        self.scale = np.asarray(FEATURE_SCALE, np.float32)
        self.robot_scale = np.asarray(ROBOT_SCALE, np.float32)
        self.human = _linears(enc.human)
        self.feature = _linears(enc.feature)[0]
        (wa, ba), self.att2 = _linears(enc.attention)
        hid = enc.config.human_hidden
        self.att_e, self.att_m, self.att_b = wa[:hid], wa[hid:], ba
        self.out = _linears(enc.out)[0]
        self.prior = _linears(model.prior.net) if model.prior is not None else None
        self.full_cov = model.config.head.covariance == "full"
        self.min_std = np.float32(model.config.head.min_std)
        if model.field is not None:
            f = model.field
            self.in_state = _linears(torch.nn.Sequential(f.in_state))[0]
            self.in_action = np.ascontiguousarray(f.in_action.weight.detach().numpy().T, dtype=np.float32)
            self.head = _linears(f.head)
            with torch.no_grad():
                model.refresh()
                self.table = model.time_table().numpy().astype(np.float32).copy()
        if self.kind == "consistency":
            levels = torch.tensor(model.config.chain_levels, dtype=torch.long)
            inv, skip, out = consistency_scalings(model.schedule, levels)
            self.c_in = (inv * skip).numpy().astype(np.float32)
            self.c_out = out.numpy().astype(np.float32)
            ab = model.schedule.alpha_bar_np[list(model.config.chain_levels)]
            self.renoise = [(np.float32(math.sqrt(a)), np.float32(math.sqrt(1.0 - a))) for a in ab]
        self.box = model.config.action_space == "box_clip"

    def encode(self, robot: np.ndarray, humans: np.ndarray, mask: np.ndarray) -> np.ndarray:
        b, h = humans.shape[0], humans.shape[1]
        maskf = mask.astype(np.float32)[..., None]
        dist = np.sqrt(humans[..., 0:1] ** 2 + humans[..., 1:2] ** 2)
        rsum = humans[..., 4:5] + robot[:, None, 4:5]
        rob = np.broadcast_to(robot[:, None, _ROBOT_JOINT], (b, h, 6))
        x = np.concatenate([rob, humans, dist, rsum], axis=-1) * (maskf / self.scale)
        (w1, b1), (w2, b2) = self.human
        e = np.maximum(np.maximum(x @ w1 + b1, 0.0) @ w2 + b2, 0.0)
        count = np.maximum(maskf.sum(axis=1), 1.0)
        mean = (e * maskf).sum(axis=1) / count
        a1 = np.maximum(e @ self.att_e + (mean @ self.att_m)[:, None, :] + self.att_b, 0.0)
        score = (a1 @ self.att2[0] + self.att2[1])[..., 0]
        any_human = mask.any(axis=1, keepdims=True)
        score = np.where(mask, score, -np.inf)
        score = np.where(any_human, score, 0.0)
        score = np.exp(score - score.max(axis=1, keepdims=True, initial=-np.inf))  # initial: zero humans
        weight = score / score.sum(axis=1, keepdims=True) * mask
        feat = np.maximum(e @ self.feature[0] + self.feature[1], 0.0)
        pooled = (weight[..., None] * feat).sum(axis=1)
        z = np.concatenate([pooled, robot / self.robot_scale], axis=-1) @ self.out[0] + self.out[1]
        return np.maximum(z, 0.0).astype(np.float32, copy=False)

    def _mlp_silu(self, layers, x: np.ndarray) -> np.ndarray:
        for i, (w, b) in enumerate(layers):
            x = x @ w + b
            if i < len(layers) - 1:
                x = _silu(x)
        return x

    def _field(self, c: np.ndarray, x: np.ndarray, i: int) -> np.ndarray:
        h = _silu(c + x @ self.in_action + self.table[i])
        return self._mlp_silu(self.head, h)

    def _project(self, x: np.ndarray) -> np.ndarray:
        if self.box:
            return np.clip(x, -1.0, 1.0)
        return x / np.maximum(np.sqrt((x * x).sum(axis=-1, keepdims=True)), 1.0)

    def sample(self, robot: np.ndarray, humans: np.ndarray, mask: np.ndarray, noise: np.ndarray) -> np.ndarray:
        z = self.encode(robot, humans, mask)
        if self.kind == "consistency":
            c = z @ self.in_state[0] + self.in_state[1]
            x, a = noise[:, 0], None
            for i in range(self.steps):
                if i > 0:
                    x = self.renoise[i][0] * a + self.renoise[i][1] * noise[:, i]
                a = self._project(self.c_in[i] * x + self.c_out[i] * self._field(c, x, i))
            return a
        if self.prior is not None:
            p = self._mlp_silu(self.prior, z)
            d = np.logaddexp(0.0, p[:, 2:4]) + self.min_std  # softplus
            off = p[:, 4] if self.full_cov else 0.0
            x = np.stack([p[:, 0] + d[:, 0] * noise[:, 0], p[:, 1] + off * noise[:, 0] + d[:, 1] * noise[:, 1]],
                         axis=1)
        else:
            x = noise
        if self.kind == "bc_gaussian":
            return self._project(x)
        c = z @ self.in_state[0] + self.in_state[1]
        for i in range(self.steps):
            x = x + self._field(c, x, i) / self.steps
        return self._project(x)
