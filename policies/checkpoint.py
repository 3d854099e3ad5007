"""Checkpoint files: weights in ``<stem>.safetensors``, everything else in ``<stem>.json``.

Loading never unpickles: tensors come from safetensors, metadata from JSON. The JSON records the
SHA-256 and size of the weights file, so a truncated or modified file is refused with a
:class:`CheckpointError` that says what is wrong, before any tensor is read.

:func:`pack` / :func:`unpack` turn nested containers of tensors (an optimizer's ``state_dict``,
RNG states) into a JSON tree plus a flat tensor dict, so that training state is saved the same
pickle-free way.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint file is missing, truncated, modified or of an unknown format."""


def checkpoint_paths(path: str | os.PathLike) -> tuple[Path, Path]:
    """(weights, metadata) paths for a stem or for either of the two file names."""
    p = Path(path)
    if p.suffix in (".safetensors", ".json"):
        p = p.with_suffix("")
    return p.with_name(p.name + ".safetensors"), p.with_name(p.name + ".json")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_checkpoint(path: str | os.PathLike, tensors: dict[str, torch.Tensor], metadata: dict[str, Any]) -> Path:
    """Write the weights and the JSON metadata (atomically: temporary files, then rename)."""
    weights, meta_path = checkpoint_paths(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    tmp_w = weights.with_name(weights.name + ".tmp")
    tmp_m = meta_path.with_name(meta_path.name + ".tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp_w))
    meta = dict(metadata)
    meta["format_version"] = FORMAT_VERSION
    meta["weights_file"] = weights.name
    meta["weights_sha256"] = _sha256(tmp_w)
    meta["weights_bytes"] = tmp_w.stat().st_size
    tmp_m.write_text(json.dumps(meta, indent=2, sort_keys=False) + "\n")
    os.replace(tmp_w, weights)
    os.replace(tmp_m, meta_path)
    return weights


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON metadata of a checkpoint (no weights read)."""
    _, meta_path = checkpoint_paths(path)
    if not meta_path.is_file():
        raise CheckpointError(f"checkpoint metadata {meta_path} does not exist")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"checkpoint metadata {meta_path} is not valid JSON: {err}") from err
    if not isinstance(meta, dict) or meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint metadata {meta_path} has format_version "
            f"{meta.get('format_version') if isinstance(meta, dict) else None!r}, expected {FORMAT_VERSION}"
        )
    return meta


def load_checkpoint(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(tensors, metadata) of a checkpoint after checking the weights' size and SHA-256."""
    weights, _ = checkpoint_paths(path)
    meta = read_metadata(path)
    if not weights.is_file():
        raise CheckpointError(f"checkpoint weights {weights} do not exist")
    size = weights.stat().st_size
    if size != meta.get("weights_bytes"):
        raise CheckpointError(
            f"checkpoint weights {weights} are {size} bytes but the metadata records "
            f"{meta.get('weights_bytes')} (truncated or replaced file)"
        )
    digest = _sha256(weights)
    if digest != meta.get("weights_sha256"):
        raise CheckpointError(
            f"checkpoint weights {weights} have SHA-256 {digest[:16]}..., the metadata records "
            f"{str(meta.get('weights_sha256'))[:16]}... (the file was modified)"
        )
    try:
        tensors = load_file(str(weights))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint weights {weights} cannot be read: {err}") from err
    return tensors, meta


def pack(obj: Any, prefix: str = "") -> tuple[Any, dict[str, torch.Tensor]]:
    """Split nested dicts/lists/tuples of tensors and JSON scalars into (JSON tree, tensors)."""
    tensors: dict[str, torch.Tensor] = {}

    def walk(o: Any, key: str) -> Any:
        if isinstance(o, torch.Tensor):
            tensors[key] = o.detach().cpu().clone()
            return {"__tensor__": key}
        if isinstance(o, dict):
            return {"__dict__": [[k, walk(v, f"{key}.{k}")] for k, v in o.items()]}
        if isinstance(o, (list, tuple)):
            return {"__list__": [walk(v, f"{key}.{i}") for i, v in enumerate(o)], "tuple": isinstance(o, tuple)}
        if o is None or isinstance(o, (bool, int, float, str)):
            return o
        raise TypeError(f"cannot pack {type(o).__name__} at {key!r}")

    return walk(obj, prefix), tensors


def unpack(tree: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """Inverse of :func:`pack`."""
    if isinstance(tree, dict):
        if "__tensor__" in tree:
            return tensors[tree["__tensor__"]]
        if "__dict__" in tree:
            return {k: unpack(v, tensors) for k, v in tree["__dict__"]}
        if "__list__" in tree:
            items = [unpack(v, tensors) for v in tree["__list__"]]
            return tuple(items) if tree.get("tuple") else items
        raise CheckpointError(f"unknown packed node {sorted(tree)}")
    return tree
