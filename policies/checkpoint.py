"""Checkpoint files: weights in ``<stem>.safetensors``, everything else in ``<stem>.json``.

Loading never unpickles: tensors come from safetensors, metadata from JSON. The JSON records the
SHA-256 and size of the weights file and (format 2) a SHA-256 of every metadata field that can
change behaviour, so a truncated or modified weights file, or an edited schedule, config,
normalisation or action space, is refused with a :class:`CheckpointError` that names what changed,
before any tensor is read.

Protected: every top-level field except the provenance in :data:`PROVENANCE_KEYS` (how and when the
weights were made, their evaluation: editing those changes no behaviour, and ``evaluation`` may be
refreshed after a re-measurement). A field added after saving that is neither is refused too.
``checkpoint_sha256`` covers the weights' digest and every protected field's digest together.

Format 1 files (weights hash only) are refused with the command that re-saves them in format 2
after checking their weights: ``python -m policies.checkpoint upgrade <stem>``.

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

FORMAT_VERSION = 2

#: Top-level metadata fields that describe where the weights came from and how they scored; not hashed.
PROVENANCE_KEYS = frozenset({
    "command", "commands", "git_commit", "training", "selection", "evaluation", "evaluation_wall_clock_minutes",
    "shipped_as", "wall_clock_minutes", "notes", "upgraded", "renamed",
})
#: Fields the checkpoint format itself writes.
_FORMAT_KEYS = frozenset({"format_version", "weights_file", "weights_sha256", "weights_bytes", "protected_sha256",
                          "checkpoint_sha256"})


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


def _canonical(value: Any) -> str:
    """The one JSON text of a value (sorted keys, no spaces), as it reads back from the file."""
    return json.dumps(json.loads(json.dumps(value)), sort_keys=True, separators=(",", ":"))


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def _protection(meta: dict[str, Any]) -> tuple[dict[str, str], str]:
    """(per-field SHA-256 of the protected fields, checkpoint_sha256 over weights + those digests)."""
    fields = {k: _digest(_canonical(v)) for k, v in meta.items() if k not in PROVENANCE_KEYS | _FORMAT_KEYS}
    whole = _digest(_canonical({"weights_sha256": meta["weights_sha256"], "weights_bytes": meta["weights_bytes"],
                                "protected_sha256": fields}))
    return fields, whole


def _finish_metadata(metadata: dict[str, Any], weights_name: str, sha: str, size: int) -> dict[str, Any]:
    meta = {k: v for k, v in metadata.items() if k not in _FORMAT_KEYS}
    meta["format_version"] = FORMAT_VERSION
    meta["weights_file"] = weights_name
    meta["weights_sha256"] = sha
    meta["weights_bytes"] = size
    meta = json.loads(json.dumps(meta))  # hash what the file will hold (tuples -> lists)
    meta["protected_sha256"], meta["checkpoint_sha256"] = _protection(meta)
    return meta


def save_checkpoint(path: str | os.PathLike, tensors: dict[str, torch.Tensor], metadata: dict[str, Any]) -> Path:
    """Write the weights and the JSON metadata (atomically: temporary files, then rename)."""
    weights, meta_path = checkpoint_paths(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    tmp_w = weights.with_name(weights.name + ".tmp")
    tmp_m = meta_path.with_name(meta_path.name + ".tmp")
    save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp_w))
    meta = _finish_metadata(metadata, weights.name, _sha256(tmp_w), tmp_w.stat().st_size)
    tmp_m.write_text(json.dumps(meta, indent=2, sort_keys=False) + "\n")
    os.replace(tmp_w, weights)
    os.replace(tmp_m, meta_path)
    return weights


def _read_json(meta_path: Path) -> Any:
    if not meta_path.is_file():
        raise CheckpointError(f"checkpoint metadata {meta_path} does not exist")
    try:
        return json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise CheckpointError(f"checkpoint metadata {meta_path} is not valid JSON: {err}") from err


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON metadata of a checkpoint after checking its protected fields (no weights read)."""
    _, meta_path = checkpoint_paths(path)
    meta = _read_json(meta_path)
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if version == 1:
        raise CheckpointError(
            f"checkpoint metadata {meta_path} is format 1 (only the weights are hashed, not the config or "
            f"normalisation); re-save it with: python -m policies.checkpoint upgrade {meta_path.with_suffix('')}")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"checkpoint metadata {meta_path} has format_version {version!r}, "
                              f"expected {FORMAT_VERSION}")
    _check_protection(meta, meta_path)
    return meta


def _check_protection(meta: dict[str, Any], meta_path: Path) -> None:
    stored = meta.get("protected_sha256")
    if not isinstance(stored, dict) or not all(k in meta for k in ("weights_sha256", "weights_bytes")):
        raise CheckpointError(f"checkpoint metadata {meta_path} lacks its protection record (protected_sha256)")
    fields, whole = _protection(meta)
    changed = sorted(k for k in fields.keys() & stored.keys() if fields[k] != stored[k])
    added = sorted(fields.keys() - stored.keys())
    missing = sorted(stored.keys() - fields.keys())
    problems = ([f"changed after saving: {', '.join(changed)}"] if changed else []) + \
               ([f"added after saving (not covered by the hash): {', '.join(added)}"] if added else []) + \
               ([f"missing: {', '.join(missing)}"] if missing else [])
    if problems:
        raise CheckpointError(f"checkpoint metadata {meta_path} protected fields {'; '.join(problems)}")
    if whole != meta.get("checkpoint_sha256"):
        raise CheckpointError(f"checkpoint metadata {meta_path}: checkpoint_sha256 does not match the weights "
                              "digest and the protected fields (the protection record was edited)")


def load_checkpoint(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(tensors, metadata) of a checkpoint after checking its protected metadata and the weights' size and SHA-256."""
    weights, _ = checkpoint_paths(path)
    meta = read_metadata(path)
    _check_weights(weights, meta)
    try:
        tensors = load_file(str(weights))
    except (SafetensorError, OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint weights {weights} cannot be read: {err}") from err
    return tensors, meta


def _check_weights(weights: Path, meta: dict[str, Any]) -> None:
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


def check_normalisation(meta: dict[str, Any], expected: dict[str, Any], *, where: str = "checkpoint") -> None:
    """CheckpointError unless each ``meta["normalisation"][k]`` present equals ``expected[k]`` (what the code uses).

    Absent keys pass (checkpoints that predate recording them); a different value, shape or type fails.
    """
    stored = meta.get("normalisation", {})
    for key, value in expected.items():
        if key not in stored:
            continue
        if _canonical(stored[key]) != _canonical(value):
            raise CheckpointError(f"{where}: normalisation {key} is {stored[key]!r} but this code uses {value!r}; "
                                  "the weights were trained with other input scaling")


def upgrade_checkpoint(path: str | os.PathLike) -> Path:
    """Re-save a format 1 checkpoint's JSON as format 2 (weights checked against the old hash, left untouched)."""
    weights, meta_path = checkpoint_paths(path)
    meta = _read_json(meta_path)
    if not isinstance(meta, dict) or meta.get("format_version") != 1:
        raise CheckpointError(f"{meta_path} is not a format 1 checkpoint (format_version "
                              f"{meta.get('format_version') if isinstance(meta, dict) else None!r})")
    _check_weights(weights, meta)
    meta = _finish_metadata({**meta, "upgraded": "format 1 -> 2 by `python -m policies.checkpoint upgrade`; "
                             "weights unchanged"}, weights.name, meta["weights_sha256"], meta["weights_bytes"])
    tmp = meta_path.with_name(meta_path.name + ".tmp")
    tmp.write_text(json.dumps(meta, indent=2, sort_keys=False) + "\n")
    os.replace(tmp, meta_path)
    return meta_path


def rename_checkpoint(source: str | os.PathLike, target: str | os.PathLike, *, policy: str, note: str) -> Path:
    """Move a checkpoint to a new stem under a new policy name; the weights are checked and left byte-identical.

    The JSON keeps everything it had, gains a ``renamed`` record (old stem and name, `note`) and is re-protected
    for its new ``policy`` and ``weights_file``. The source pair is removed only after the target is written.
    """
    weights, meta_path = checkpoint_paths(source)
    meta = read_metadata(source)
    _check_weights(weights, meta)
    new_weights, new_meta_path = checkpoint_paths(target)
    if new_weights.exists() or new_meta_path.exists():
        raise CheckpointError(f"refusing to overwrite {new_meta_path.with_suffix('')}: it exists")
    history = [*meta.get("renamed", []), {"from": meta_path.with_suffix("").name, "policy": meta.get("policy"),
                                          "note": note}]
    body = {k: v for k, v in meta.items() if k not in _FORMAT_KEYS}
    body.update(policy=policy, shipped_as=str(Path("policies/checkpoints") / new_meta_path.with_suffix("").name),
                renamed=history)
    out = _finish_metadata(body, new_weights.name, meta["weights_sha256"], meta["weights_bytes"])
    os.replace(weights, new_weights)
    tmp = new_meta_path.with_name(new_meta_path.name + ".tmp")
    tmp.write_text(json.dumps(out, indent=2, sort_keys=False) + "\n")
    os.replace(tmp, new_meta_path)
    meta_path.unlink()
    read_metadata(target)  # the new JSON's protection record holds (the weights were moved, not rewritten)
    return new_meta_path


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


def main(argv: list[str] | None = None) -> int:
    """``python -m policies.checkpoint upgrade STEM...`` re-saves format 1 metadata; ``verify STEM...`` checks;
    ``rename SOURCE TARGET --policy NAME --note TEXT`` moves a checkpoint to a new stem and name."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m policies.checkpoint", description=main.__doc__)
    parser.add_argument("action", choices=("upgrade", "verify", "rename"))
    parser.add_argument("stems", nargs="+")
    parser.add_argument("--policy", help="rename: the checkpoint's new policy name")
    parser.add_argument("--note", default="", help="rename: why (kept in the JSON's renamed record)")
    args = parser.parse_args(argv)
    if args.action == "rename":
        if len(args.stems) != 2 or not args.policy:
            parser.error("rename takes SOURCE TARGET and --policy NAME")
        try:
            print(f"renamed to {rename_checkpoint(*args.stems, policy=args.policy, note=args.note)}")
        except CheckpointError as err:
            print(f"error: {err}")
            return 2
        return 0
    for stem in args.stems:
        try:
            if args.action == "upgrade":
                print(f"upgraded {upgrade_checkpoint(stem)}")
            load_checkpoint(stem)
            print(f"verified {stem}")
        except CheckpointError as err:
            print(f"error: {err}")
            return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
