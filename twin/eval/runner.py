"""Fixed-seed evaluation of a policy in the kinematic world, and the run folder it writes.

``evaluate`` runs episodes 0..episodes-1 of ``seed`` (or the given ``episode_ids``) in chunks of
``batch_size`` parallel slots (``autoreset=False``). Episode k's scene comes from its own streams, and
a stochastic policy gets ``generator=twin.noise.EpisodeNoise(seed, ids, step)`` at every step, so
episode k of seed s is the same rollout whatever the batch size, chunking or episode count.
``run_in_folder`` appends each finished episode to a run folder (``twin.eval.run_folder``) and
resumes one: a resumed run's summary.json equals an uninterrupted run's.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from twin.crowd.kinematic import EpisodeRecord, KinematicWorld, WorldConfig
from twin.eval.run_folder import RunFolder, open_run_folder
from twin.eval.stats import summarize
from twin.noise import EpisodeNoise, check_seed
from twin.provenance import machine_info  # noqa: F401  (re-exported: scripts import it from here)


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
    episode_ids: Sequence[int] | None = None,
    on_records: Callable[[list[EpisodeRecord]], None] | None = None,
) -> EvalResult:
    """Run episodes 0..episodes-1 (or `episode_ids`) of `seed`; returns records (by id), summary, timings.

    `on_records` receives each step's finished episodes as they finish (a run folder's journal).
    """
    seed = check_seed(seed)
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    todo = np.arange(episodes, dtype=np.int64) if episode_ids is None else np.asarray(episode_ids, dtype=np.int64)
    records: list[EpisodeRecord] = []
    act_times: list[float] = []
    t0 = time.perf_counter()
    prog = _progress(progress)
    with prog:
        task = prog.add_task(description or f"{policy.name} {world_config.scenario.kind}", total=len(todo))
        for start in range(0, len(todo), batch_size):
            ids = todo[start:start + batch_size]
            world = KinematicWorld(replace(world_config, num_envs=len(ids), autoreset=False))
            obs = world.reset(seed=seed, episode_ids=ids)
            step = 0
            while not world.all_done:
                noise = EpisodeNoise(seed, ids, step)
                ta = time.perf_counter()
                action = policy.act(obs, generator=noise)
                act_times.append(time.perf_counter() - ta)
                obs, _, _, _, info = world.step(action)
                step += 1
                finished = info["episodes"]
                if finished:
                    records.extend(finished)
                    if on_records is not None:
                        on_records(list(finished))
                    prog.update(task, advance=len(finished))
    records.sort(key=lambda r: r.episode_id)
    return EvalResult(records=records, summary=summarize(records), act_times_s=act_times,
                      wall_s=time.perf_counter() - t0)


def run_in_folder(
    policy, world_config: WorldConfig, folder: RunFolder, *, episodes: int, seed: int, batch_size: int = 256,
    progress: bool = True, description: str | None = None,
) -> EvalResult:
    """Evaluate the episodes `folder` lacks, appending each as it finishes; then write csv and summary.

    A KeyboardInterrupt leaves every finished episode in the folder's journal (the same call resumes).
    The returned result holds every episode (loaded and new); timings cover this call only.
    """
    todo = [k for k in range(episodes) if k not in folder.done]
    done_before = len(folder.done)
    result = evaluate(policy, world_config, episodes=episodes, seed=seed, batch_size=batch_size,
                      progress=progress, description=description, episode_ids=todo,
                      on_records=lambda recs: folder.append(recs)) if todo else None
    records = [EpisodeRecord(**r) for r in folder.sorted_records()]
    if [r.episode_id for r in records] != list(range(episodes)):
        raise RuntimeError(f"run folder {folder.path} holds episodes other than 0..{episodes - 1}")
    summary = summarize(records)
    act = np.asarray(result.act_times_s if result else [])
    provenance = {
        "machine": machine_info(),
        "timing": {
            "wall_s": result.wall_s if result else 0.0,
            "episodes_run": len(todo), "episodes_resumed": done_before,
            "act_calls": int(act.size),
            "act_median_ms_per_call": float(np.median(act) * 1e3) if act.size else None,
            "act_max_ms_per_call": float(act.max() * 1e3) if act.size else None,
        },
    }
    folder.finish(summary, provenance=provenance)
    return EvalResult(records=records, summary=summary, act_times_s=list(act), wall_s=result.wall_s if result else 0.0)


def _progress(enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    disable=not enabled, transient=False)


def write_run(out_dir: Path, result: EvalResult, config: dict, *, overwrite: bool = False) -> Path:
    """Write a finished result as a run folder (config, journal, csv, summary last); returns summary.json."""
    folder = open_run_folder(out_dir, config, overwrite=overwrite)
    folder.append(result.records)
    act = np.asarray(result.act_times_s)
    return folder.finish(result.summary, provenance={"machine": machine_info(), "timing": {
        "wall_s": result.wall_s, "act_calls": int(act.size),
        "act_median_ms_per_call": float(np.median(act) * 1e3) if act.size else None}})
