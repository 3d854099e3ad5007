"""Fixed-seed evaluation of a policy in the kinematic world, and the files a run writes.

``evaluate`` runs episodes 0..episodes-1 of ``seed`` in chunks of ``batch_size`` parallel slots
(``autoreset=False``), so episode k is the same scene whatever the batch size. A stochastic policy
gets ``generator=np.random.default_rng([seed, chunk_index, 1])`` for each chunk: the same seed
gives the same result.
"""

from __future__ import annotations

import csv
import json
import platform
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from twin.crowd.kinematic import EpisodeRecord, KinematicWorld, WorldConfig
from twin.eval.stats import summarize


@dataclass
class EvalResult:
    records: list[EpisodeRecord]
    summary: dict
    #: Wall-clock of the policy's act() calls, s, one entry per batched call.
    act_times_s: list[float]
    wall_s: float


def evaluate(
    policy,
    world_config: WorldConfig,
    *,
    episodes: int,
    seed: int,
    batch_size: int = 256,
    progress: bool = True,
    description: str | None = None,
) -> EvalResult:
    """Run `episodes` fixed-seed episodes of `policy`; returns records, summary and timings."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    records: list[EpisodeRecord] = []
    act_times: list[float] = []
    t0 = time.perf_counter()
    prog = _progress(progress)
    with prog:
        task = prog.add_task(description or f"{policy.name} {world_config.scenario.kind}", total=episodes)
        for chunk, start in enumerate(range(0, episodes, batch_size)):
            ids = np.arange(start, min(start + batch_size, episodes))
            world = KinematicWorld(replace(world_config, num_envs=len(ids), autoreset=False))
            obs = world.reset(seed=seed, episode_ids=ids)
            gen = np.random.default_rng([seed, chunk, 1])
            while not world.all_done:
                ta = time.perf_counter()
                action = policy.act(obs, generator=gen)
                act_times.append(time.perf_counter() - ta)
                obs, _, _, _, info = world.step(action)
                records.extend(info["episodes"])
                prog.update(task, advance=len(info["episodes"]))
    records.sort(key=lambda r: r.episode_id)
    return EvalResult(records=records, summary=summarize(records), act_times_s=act_times,
                      wall_s=time.perf_counter() - t0)


def _progress(enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    disable=not enabled, transient=False)


def machine_info() -> dict:
    """Where a number was measured: CPU, cores, Python and key package versions."""
    import importlib.metadata as md
    import os

    versions = {}
    for pkg in ("numpy", "numba", "scipy", "torch", "mujoco", "dm-control"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "packages": versions,
            "load_average_1min": os.getloadavg()[0]}


def write_run(out_dir: Path, result: EvalResult, config: dict) -> Path:
    """Write summary.json (summary + resolved config + machine) and episodes.csv to `out_dir`."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    act = np.asarray(result.act_times_s)
    summary = dict(result.summary)
    summary["config"] = config
    summary["timing"] = {
        "wall_s": result.wall_s,
        "act_calls": int(act.size),
        "act_median_ms_per_call": float(np.median(act) * 1e3) if act.size else float("nan"),
        "act_max_ms_per_call": float(act.max() * 1e3) if act.size else float("nan"),
    }
    summary["machine"] = machine_info()
    # Write to a temporary name first so an interrupted run never leaves a half-written summary.
    tmp = out_dir / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, default=_json_default))
    tmp.replace(out_dir / "summary.json")
    with open(out_dir / "episodes.csv", "w", newline="") as f:
        fields = list(asdict(result.records[0]).keys()) if result.records else []
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for r in result.records:
            writer.writerow(asdict(r))
    return out_dir / "summary.json"


def _json_default(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj)}")
