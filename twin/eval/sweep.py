"""Sweeps: a grid of evaluation cells run by parallel worker processes or a Ray cluster, resumable, one tidy CSV.

A cell is one fixed-seed evaluation: ``world="kinematic"`` is a ``twin eval`` run (the batched
CrowdNav-equivalent world), ``world="twin"`` a ``twin validate`` run (the MuJoCo closed loop, where
wheels and perception apply). The grid is the product policies x scenarios x humans x visibility
x wheels x perception x seeds for each world (kinematic cells have no wheels or perception: they
appear once, with ``-`` in those columns).

Sweep folder::

    sweep.json        the grid (and its digest): a restart with another grid is refused
    cells/<key>.json  one file per finished cell, written atomically as it finishes
    sweep.csv         one row per cell in grid order: factors, then metrics (mean, 95% bounds)
    timing.json       wall-clock per cell and for the whole run (kept out of the CSV, which must
                      not depend on the machine or the worker count)
    plots/*.png       success rate and return against the human count

Resuming: the same command skips cells whose file exists, so a killed sweep restarted gives the
same CSV as an uninterrupted one (each cell's result depends only on the cell: seeds are keyed by
(seed, episode[, step]) and each worker process runs one thread). With ``workers > 1`` cells run
in spawned processes (one thread each); with ``ray_address`` each cell is a Ray task.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import socket
import time
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from pathlib import Path

WORLDS = ("kinematic", "twin")
SCENARIOS = ("circle", "square")
VISIBILITY = ("visible", "invisible")
WHEELS = ("rollers", "fast")
PERCEPTION = ("ground-truth", "lidar")
#: Summary keys reported for every cell, and those only the twin has.
METRICS = ("success_rate", "collision_rate", "timeout_rate", "mean_time_to_goal_s", "mean_return",
           "discomfort_frequency", "min_distance_m", "path_length_m")
TWIN_METRICS = ("velocity_tracking_rmse_m_s", "latency_mean_s", "deadline_miss_rate", "jerk_rms_m_s3")
FACTORS = ("world", "policy", "scenario", "humans", "visibility", "wheels", "perception", "seed")


class SweepError(ValueError):
    """A sweep that cannot start (bad grid, folder holding another sweep, unreachable cluster)."""


@dataclass(frozen=True, kw_only=True)
class Cell:
    """One evaluation of the grid."""

    world: str
    policy: str
    scenario: str
    humans: int
    visibility: str
    wheels: str  # "-" for kinematic cells
    perception: str  # "-" for kinematic cells
    seed: int
    episodes: int
    device_profile: str  # "-" for kinematic cells

    @property
    def key(self) -> str:
        """File-name-safe id, readable and unique within a grid."""
        parts = [self.world, self.policy, self.scenario, f"h{self.humans}", self.visibility]
        if self.world == "twin":
            parts += [self.wheels, self.perception, self.device_profile]
        parts += [f"s{self.seed}", f"e{self.episodes}"]
        return "_".join(p.replace(":", "-").replace("/", "-") for p in parts)


def _tuple(value) -> tuple:
    return tuple(value) if isinstance(value, (list, tuple)) else (value,)


@dataclass(frozen=True, kw_only=True)
class SweepGrid:
    """The factors of a sweep (each a tuple of values) and the run settings shared by every cell."""

    worlds: tuple[str, ...] = ("kinematic",)
    policies: tuple[str, ...] = ("orca",)
    scenarios: tuple[str, ...] = ("circle",)
    humans: tuple[int, ...] = (5,)
    visibility: tuple[str, ...] = ("visible",)
    wheels: tuple[str, ...] = ("rollers",)
    perception: tuple[str, ...] = ("ground-truth",)
    seeds: tuple[int, ...] = (0,)
    episodes: int = 100
    #: Action latency profile of twin cells (twin.latency), e.g. 'jetson-agx-orin', 'zero'.
    device_profile: str = "jetson-agx-orin"
    #: Parallel episodes of a kinematic cell (the result does not depend on it).
    batch_size: int = 256

    def __post_init__(self) -> None:
        for f in ("worlds", "policies", "scenarios", "humans", "visibility", "wheels", "perception", "seeds"):
            value = _tuple(getattr(self, f))
            object.__setattr__(self, f, value)
            if not value:
                raise SweepError(f"empty sweep grid: {f} has no values")
            if len(set(value)) != len(value):
                raise SweepError(f"SweepGrid.{f} repeats a value: {list(value)}")
        for f, allowed in (("worlds", WORLDS), ("scenarios", SCENARIOS), ("visibility", VISIBILITY),
                           ("wheels", WHEELS), ("perception", PERCEPTION)):
            bad = [v for v in getattr(self, f) if v not in allowed]
            if bad:
                raise SweepError(f"SweepGrid.{f}: {bad} not in {list(allowed)}")
        for f in ("humans", "seeds"):
            bad = [v for v in getattr(self, f) if not (isinstance(v, int) and not isinstance(v, bool) and v >= 0)]
            if bad:
                raise SweepError(f"SweepGrid.{f} must be non-negative ints, got {bad}")
        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise SweepError(f"SweepGrid.episodes must be an int >= 1, got {self.episodes!r}")
        if not (isinstance(self.batch_size, int) and self.batch_size >= 1):
            raise SweepError(f"SweepGrid.batch_size must be an int >= 1, got {self.batch_size!r}")

    @classmethod
    def from_dict(cls, data: dict) -> SweepGrid:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise SweepError(f"unknown sweep setting(s) {unknown}; known: {sorted(names)}")
        return cls(**{k: (_tuple(v) if isinstance(v, list) else v) for k, v in data.items()})

    @classmethod
    def from_file(cls, path: Path) -> SweepGrid:
        """A grid from a TOML or JSON file whose keys are the fields (lists or single values)."""
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise SweepError(f"cannot read sweep config {path}: {exc.strerror}") from exc
        try:
            if path.suffix == ".json":
                data = json.loads(text)
            else:
                import tomllib

                data = tomllib.loads(text)
        except ValueError as exc:
            raise SweepError(f"{path}: {exc}") from exc
        return cls.from_dict(data)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def cells(self) -> list[Cell]:
        """Every cell, in grid order (world, policy, scenario, humans, visibility, wheels, perception, seed)."""
        out = []
        for world in self.worlds:
            wheels = self.wheels if world == "twin" else ("-",)
            perception = self.perception if world == "twin" else ("-",)
            profile = self.device_profile if world == "twin" else "-"
            for pol, sc, h, vis, wh, pe, seed in itertools.product(self.policies, self.scenarios, self.humans,
                                                                   self.visibility, wheels, perception, self.seeds):
                out.append(Cell(world=world, policy=pol, scenario=sc, humans=h, visibility=vis, wheels=wh,
                                perception=pe, seed=seed, episodes=self.episodes, device_profile=profile))
        return out


# -- running one cell ---------------------------------------------------------------------------------------

@lru_cache(maxsize=16)
def _policy(factory, name: str):
    """One instance per worker process and policy (loading weights once, not once per cell).

    `factory(name)` builds a policy (``policies.base.make_policy``): handed in by the caller,
    because twin does not import policies outside the CLI; it pickles by reference to workers.
    """
    return factory(name)


def _flatten(summary: dict, keys) -> dict:
    row = {}
    for key in keys:
        s = summary.get(key)
        if isinstance(s, dict) and "mean" in s:
            lo, hi = s.get("ci95", (math.nan, math.nan))
            row[key] = s["mean"]
            row[f"{key}_ci_low"] = lo
            row[f"{key}_ci_high"] = hi
        else:
            row[key] = row[f"{key}_ci_low"] = row[f"{key}_ci_high"] = math.nan
    return row


def run_cell(cell: Cell, policy_factory, batch_size: int = 256) -> dict:
    """Evaluate one cell with ``policy_factory(cell.policy)``; returns {"cell", "metrics", timing}. Pure given
    the cell."""
    import torch

    torch.set_num_threads(1)  # one core per worker: results must not depend on thread scheduling
    from twin.crowd.scenarios import ScenarioConfig

    t0, c0, started = time.perf_counter(), time.process_time(), time.time()
    policy = _policy(policy_factory, cell.policy)
    scenario = ScenarioConfig(kind=cell.scenario, num_humans=cell.humans)
    if cell.world == "kinematic":
        from twin.crowd.kinematic import WorldConfig
        from twin.eval.runner import evaluate

        result = evaluate(policy, WorldConfig(scenario=scenario, visibility=cell.visibility), episodes=cell.episodes,
                          seed=cell.seed, batch_size=batch_size, progress=False)
        metrics = _flatten(result.summary, METRICS)
        metrics.update({k: math.nan for k in _twin_columns()})
    else:
        from twin.latency import LatencyModel
        from twin.loop import LoopConfig, validate

        config = LoopConfig(scenario=scenario, robot_visible=cell.visibility == "visible", wheels=cell.wheels,
                            perception=cell.perception, latency=LatencyModel.parse(cell.device_profile))
        result = validate(policy, config, episodes=cell.episodes, seed=cell.seed, progress=False)
        metrics = _flatten(result.summary, METRICS + TWIN_METRICS)
        metrics["physics_failures"] = result.summary.get("physics_failures", 0)
    metrics["episodes"] = cell.episodes
    # Timing stays out of the CSV: it depends on the machine, the load and the worker count.
    return {"cell": asdict(cell), "metrics": metrics, "wall_s": time.perf_counter() - t0,
            "cpu_s": time.process_time() - c0, "started_at": started, "finished_at": time.time(), "pid": os.getpid()}


def _twin_columns() -> list[str]:
    cols = []
    for k in TWIN_METRICS:
        cols += [k, f"{k}_ci_low", f"{k}_ci_high"]
    return cols + ["physics_failures"]


def csv_columns() -> list[str]:
    cols = list(FACTORS) + ["episodes"]
    for k in METRICS:
        cols += [k, f"{k}_ci_low", f"{k}_ci_high"]
    return cols + _twin_columns()


# -- executors ------------------------------------------------------------------------------------------------

def check_ray_address(address: str, timeout_s: float = 3.0) -> None:
    """Refuse an unreachable cluster before any work: 'local' starts one here; else host:port must answer."""
    if address in ("local", "auto"):
        return
    addr = address.removeprefix("ray://")
    host, _, port = addr.rpartition(":")
    if not host or not port.isdigit():
        raise SweepError(f"--ray-address must be host:port, ray://host:port or 'local', got {address!r}")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        raise SweepError(f"Ray cluster at {address} is unreachable ({exc.strerror or exc})") from exc


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")


def _run_local(todo: list[Cell], workers: int, factory, batch_size: int, on_done) -> None:
    if workers == 1:
        for cell in todo:
            on_done(run_cell(cell, factory, batch_size))
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("spawn")  # no forked torch/numba/MuJoCo state in the workers
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker) as pool:
        futures = [pool.submit(run_cell, cell, factory, batch_size) for cell in todo]
        for fut in as_completed(futures):
            on_done(fut.result())


def _run_ray(todo: list[Cell], address: str, factory, batch_size: int, on_done) -> None:
    import ray  # optional: the `cluster` extra

    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_cell)
    pending = [remote.remote(cell, factory, batch_size) for cell in todo]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            on_done(ray.get(ref))


# -- the sweep ------------------------------------------------------------------------------------------------

@dataclass
class SweepResult:
    rows: list[dict]
    cells_run: int
    cells_skipped: int
    wall_s: float
    csv_path: Path
    #: Per cell key: wall_s, cpu_s, started_at, finished_at (epoch s), pid (of this run's cells and earlier ones).
    timing: dict
    started_at: float


def prepare_folder(out: Path, grid: SweepGrid, overwrite: bool = False) -> Path:
    """Check (before any work) that `out` is empty, or holds this very grid (resume), or may be replaced."""
    from twin.paths import OutputPathError, check_output_dir

    try:
        out = check_output_dir(out)
    except OutputPathError as exc:
        raise SweepError(str(exc)) from exc
    manifest = out / "sweep.json"
    if manifest.exists() and not overwrite:
        stored = json.loads(manifest.read_text())
        if stored.get("digest") != grid.digest():
            raise SweepError(f"{out} holds another sweep (grid {stored.get('digest')}, this one {grid.digest()}); "
                             "use another --out or --overwrite")
    return out


def run_sweep(grid: SweepGrid, out: Path, *, policy_factory, workers: int = 1, ray_address: str | None = None,
              overwrite: bool = False, progress: bool = True, plots: bool = True) -> SweepResult:
    """Run the cells of `grid` not yet in `out` and write sweep.csv (see the module docstring).

    `policy_factory(name)` builds a policy (``policies.base.make_policy``)."""
    from twin.provenance import provenance, write_csv, write_json

    if workers < 1:
        raise SweepError(f"workers must be >= 1, got {workers}")
    if ray_address is not None:
        check_ray_address(ray_address)
    out = prepare_folder(out, grid, overwrite)
    cells_dir = out / "cells"
    if overwrite and cells_dir.exists():
        for f in cells_dir.glob("*.json"):
            f.unlink()
    cells_dir.mkdir(parents=True, exist_ok=True)
    write_json(out / "sweep.json", {"digest": grid.digest(), "grid": grid.to_dict(), "cells": len(grid.cells())})
    cells = grid.cells()
    todo = [c for c in cells if not (cells_dir / f"{c.key}.json").exists()]
    t0, started_at = time.perf_counter(), time.time()
    from tqdm import tqdm

    bar = tqdm(total=len(cells), initial=len(cells) - len(todo), desc="sweep", unit="cell", disable=not progress)

    def on_done(result: dict) -> None:
        cell = Cell(**result["cell"])
        write_json(cells_dir / f"{cell.key}.json", result)
        bar.update(1)

    try:
        if ray_address is not None:
            _run_ray(todo, ray_address, policy_factory, grid.batch_size, on_done)
        else:
            _run_local(todo, workers, policy_factory, grid.batch_size, on_done)
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    rows, timing = [], {}
    for c in cells:
        result = json.loads((cells_dir / f"{c.key}.json").read_text())
        rows.append({**{f: result["cell"][f] for f in FACTORS}, **result["metrics"]})
        timing[c.key] = {k: result.get(k) for k in ("wall_s", "cpu_s", "started_at", "finished_at", "pid")}
    csv_path = write_csv(out / "sweep.csv", rows, fieldnames=csv_columns())
    write_json(out / "timing.json", {"workers": workers, "ray_address": ray_address, "wall_s_this_run": wall,
                                     "started_at": started_at, "cells_run": len(todo), "cells": timing,
                                     **provenance()})
    if plots:
        plot_sweep(rows, out / "plots")
    return SweepResult(rows=rows, cells_run=len(todo), cells_skipped=len(cells) - len(todo), wall_s=wall,
                       csv_path=csv_path, timing=timing, started_at=started_at)


def plot_sweep(rows: list[dict], folder: Path) -> list[Path]:
    """Success rate and return against the human count: a line per policy, a panel per world/visibility."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    panels = sorted({(r["world"], r["visibility"], r["wheels"], r["perception"], r["scenario"]) for r in rows})
    paths = []
    for metric, label in (("success_rate", "success rate"), ("mean_return", "discounted return")):
        fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.6), squeeze=False)
        for ax, panel in zip(axes[0], panels, strict=True):
            sel = [r for r in rows if (r["world"], r["visibility"], r["wheels"], r["perception"], r["scenario"])
                   == panel]
            for pol in sorted({r["policy"] for r in sel}):
                pts = {}
                for r in sel:
                    if r["policy"] == pol:
                        pts.setdefault(r["humans"], []).append(r)
                hs = sorted(pts)
                mean = [np.mean([r[metric] for r in pts[h]]) for h in hs]
                lo = [np.mean([r[f"{metric}_ci_low"] for r in pts[h]]) for h in hs]
                hi = [np.mean([r[f"{metric}_ci_high"] for r in pts[h]]) for h in hs]
                ax.plot(hs, mean, "o-", label=pol)
                ax.fill_between(hs, lo, hi, alpha=0.2)
            world, vis, wheels, perc, sc = panel
            ax.set_title(f"{world} {sc} {vis}" + (f"\n{wheels}, {perc}" if world == "twin" else ""), fontsize=9)
            ax.set_xlabel("humans")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        fig.tight_layout()
        path = folder / f"{metric}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths
