"""Shipping a trained model: safetensors weights + JSON with config, exact command, commit, wall-clock, evaluation."""

from __future__ import annotations

from pathlib import Path

import torch

from policies.checkpoint import save_checkpoint
from policies.training.run import RunFolder


def provenance(run: RunFolder) -> dict:
    """Where the weights came from: the exact command (and every resumed segment's), commit, wall-clock."""
    return {"command": run.command, "commands": list(run.commands), "git_commit": run.git_commit,
            "wall_clock_minutes": round(run.minutes(), 2)}


def ship(stem: str | Path, tensors: dict[str, torch.Tensor], *, run: RunFolder, metadata: dict,
         evaluation: dict | None = None, selection: dict | None = None) -> Path:
    """Write `tensors` and `metadata` (config, normalisation: what the loader needs) plus the run's
    provenance, and the `evaluation` / `selection` when given, as ``<stem>.safetensors`` + ``<stem>.json``
    (atomic; loading checks the SHA-256, never unpickles). Returns the weights path."""
    meta = {**metadata, **provenance(run)}
    if evaluation is not None:
        meta["evaluation"] = evaluation
    if selection is not None:
        meta["selection"] = selection
    return save_checkpoint(stem, tensors, meta)
