"""Replay buffer of n-step transitions and the per-environment n-step accumulator.

States are stored compactly (``policies.nets.state_arrays``): robot (6), humans (H, 5), mask (H).
Actions are normalised goal-frame velocities (v_goal / v_pref, in the action domain of
policies.action_space). A transition holds
the discounted n-step reward sum ``ret`` and ``discount`` = gamma^m for the m steps it spans, or 0
when the episode terminated (collision or goal) inside them; a timeout keeps its bootstrap.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from policies.nets import StateTensors

_FIELDS = ("robot", "humans", "mask", "action", "ret", "discount", "next_robot", "next_humans", "next_mask")


@dataclass
class Transitions:
    """A batch of n-step transitions as numpy arrays (see the module docstring)."""

    robot: np.ndarray
    humans: np.ndarray
    mask: np.ndarray
    action: np.ndarray
    ret: np.ndarray
    discount: np.ndarray
    next_robot: np.ndarray
    next_humans: np.ndarray
    next_mask: np.ndarray

    def __len__(self) -> int:
        return int(self.action.shape[0])

    def tensors(self) -> dict[str, torch.Tensor | StateTensors]:
        return {
            "s": StateTensors(robot=torch.from_numpy(self.robot), humans=torch.from_numpy(self.humans),
                              mask=torch.from_numpy(self.mask)),
            "a": torch.from_numpy(self.action),
            "ret": torch.from_numpy(self.ret),
            "discount": torch.from_numpy(self.discount),
            "next_s": StateTensors(robot=torch.from_numpy(self.next_robot),
                                   humans=torch.from_numpy(self.next_humans),
                                   mask=torch.from_numpy(self.next_mask)),
        }


class ReplayBuffer:
    """Ring buffer of n-step transitions for scenes with exactly `max_humans` slots."""

    def __init__(self, capacity: int, max_humans: int) -> None:
        if capacity < 1:
            raise ValueError(f"ReplayBuffer capacity must be >= 1, got {capacity}")
        h = max_humans
        self.capacity = capacity
        self.max_humans = h
        self.data = {
            "robot": np.zeros((capacity, 6), np.float32),
            "humans": np.zeros((capacity, h, 5), np.float32),
            "mask": np.zeros((capacity, h), bool),
            "action": np.zeros((capacity, 2), np.float32),
            "ret": np.zeros((capacity,), np.float32),
            "discount": np.zeros((capacity,), np.float32),
            "next_robot": np.zeros((capacity, 6), np.float32),
            "next_humans": np.zeros((capacity, h, 5), np.float32),
            "next_mask": np.zeros((capacity, h), bool),
        }
        self.size = 0
        self.pos = 0

    def __len__(self) -> int:
        return self.size

    def add(self, batch: Transitions) -> None:
        n = len(batch)
        if n == 0:
            return
        if n > self.capacity:
            raise ValueError(f"cannot add {n} transitions to a buffer of capacity {self.capacity}")
        idx = (self.pos + np.arange(n)) % self.capacity
        for name in _FIELDS:
            self.data[name][idx] = getattr(batch, name)
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, rng: np.random.Generator, *, limit: int | None = None) -> Transitions:
        """Uniform sample (with replacement); `limit` restricts it to the first `limit` slots."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        high = self.size if limit is None else min(limit, self.size)
        idx = rng.integers(0, high, size=batch_size)
        return Transitions(**{name: self.data[name][idx] for name in _FIELDS})

    def save(self, path: Path) -> None:
        """Write the filled part as .npz (plain arrays, loadable without pickle)."""
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, size=np.int64(self.size), pos=np.int64(self.pos),
                 **{name: self.data[name][: self.size] for name in _FIELDS})
        tmp.replace(path)

    def load(self, path: Path) -> None:
        with np.load(path, allow_pickle=False) as f:
            size = int(f["size"])
            if size > self.capacity or f["humans"].shape[1:] != self.data["humans"].shape[1:]:
                raise ValueError(f"replay file {path} does not fit this buffer")
            for name in _FIELDS:
                self.data[name][:size] = f[name]
            self.size, self.pos = size, int(f["pos"]) % self.capacity


class NStepAccumulator:
    """Turns per-step (s, a, r) of `num_envs` auto-resetting environments into n-step transitions."""

    def __init__(self, num_envs: int, n_step: int) -> None:
        if n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        self.n = n_step
        # Per env: list of [robot, humans, mask, action, ret, discount_so_far] of pending starts.
        self.pending: list[list[list]] = [[] for _ in range(num_envs)]

    def reset(self) -> None:
        for p in self.pending:
            p.clear()

    def step(
        self,
        state: tuple[np.ndarray, np.ndarray, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        gamma: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        next_state: tuple[np.ndarray, np.ndarray, np.ndarray],
        final_state: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> Transitions | None:
        """Fold one vector step in; returns the transitions completed by it (or None).

        state/next_state/final_state: compact arrays of all envs before the step, after it (new
        episode's first state where an env reset) and reached by the step before any reset.
        """
        out: list[tuple] = []
        robot, humans, mask = state
        for e, pend in enumerate(self.pending):
            pend.append([robot[e], humans[e], mask[e], action[e], 0.0, 1.0])
            for item in pend:
                item[4] += item[5] * float(reward[e])
                item[5] *= float(gamma[e])
            done = bool(terminated[e] or truncated[e])
            if done:
                src = final_state
                for item in pend:
                    disc = 0.0 if terminated[e] else item[5]
                    out.append((*item[:5], disc, src[0][e], src[1][e], src[2][e]))
                pend.clear()
            elif len(pend) == self.n:
                item = pend.pop(0)
                out.append((*item[:5], item[5], next_state[0][e], next_state[1][e], next_state[2][e]))
        if not out:
            return None
        cols = list(zip(*out, strict=True))
        return Transitions(
            robot=np.stack(cols[0]).astype(np.float32), humans=np.stack(cols[1]).astype(np.float32),
            mask=np.stack(cols[2]).astype(bool), action=np.stack(cols[3]).astype(np.float32),
            ret=np.asarray(cols[4], np.float32), discount=np.asarray(cols[5], np.float32),
            next_robot=np.stack(cols[6]).astype(np.float32), next_humans=np.stack(cols[7]).astype(np.float32),
            next_mask=np.stack(cols[8]).astype(bool),
        )
