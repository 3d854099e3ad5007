"""The `twin` command: evaluation runs (and, as they land, twin validation, videos, tuning)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Validate crowd-navigation policies: kinematic CrowdNav world and MuJoCo twin.")
console = Console()

#: The arena options of `twin validate` and `twin render` (defaults in the signatures: open, 10 m, on).
ArenaOption = Annotated[str, typer.Option(
    help="'open' (CrowdNav's wall-less floor, the default) or 'walls' (a closed square of half size "
    "--arena-half-size: a map the LiDAR can localise against).")]
ArenaHalfSizeOption = Annotated[float, typer.Option(
    help="Half size of the walled arena, m (walls on |x|, |y| = this); must clear the scenario's starts and "
    "goals by 1 m (circle: >= 5.8 m, square: >= 11.3 m).")]
LocalizationOption = Annotated[bool, typer.Option(
    "--localization/--no-localization", help="With --perception lidar and --arena walls: correct the wheel "
    "odometry by scan matching against the walls (tracking, NavState and command heading use the localised "
    "pose); off: raw odometry.")]
ARENAS = ("open", "walls")
#: `--pedestrian-look` of `twin validate` and `twin render` (LoopConfig.pedestrian_look; default body).
PedestrianLookOption = Annotated[str, typer.Option(
    help="What the LiDAR sees of a pedestrian: 'body' (the 0.3 m capsule, CrowdNav's disc) or 'legs' (two "
    "walking legs at the scan height; the body still collides). The detector and the perception metrics follow.")]
PEDESTRIAN_LOOKS = ("body", "legs")


@app.callback()
def _headless_default() -> None:
    """Headless by default: without a display, MuJoCo's renderer is EGL unless MUJOCO_GL says otherwise
    (dm_control probes GLFW on import otherwise, and warns about the missing X display)."""
    import os

    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


@app.command("eval")
def eval_cmd(
    policy: str = typer.Option("orca", help="Registered policy name (see `twin policies`)."),
    world: str = typer.Option("kinematic", help="World to run in: 'kinematic' (CrowdNav-equivalent)."),
    scenario: str = typer.Option("circle", help="'circle' or 'square' crossing."),
    humans: int = typer.Option(5, min=0, help="Number of humans."),
    invisible: bool = typer.Option(False, "--invisible/--visible", help="Robot invisible to the humans."),
    episodes: int = typer.Option(500, min=1, help="Number of fixed-seed test episodes."),
    seed: int = typer.Option(0, help="Seed in [0, 2**63): episode k's scene, visibility and policy noise come from "
                             "SplitMix64 streams keyed by (seed, k) (noise also by step), whatever the batching."),
    out: Path | None = typer.Option(None, help="Run folder: config.json, episodes.jsonl (as episodes finish), "
                                    "episodes.csv and summary.json (last)."),
    overwrite: bool = typer.Option(False, help="Replace the results already in --out."),
    resume: bool = typer.Option(False, help="Continue the interrupted run in --out (same config): run only the "
                                "missing episodes."),
    nfe: int | None = typer.Option(None, min=1, help="Function evaluations per action (learned policies)."),
    sampler: str | None = typer.Option(None, help="Diffusion sampler of the teacher: 'ddpm' or 'ddim' (ODE)."),
    checkpoint: Path | None = typer.Option(None, help="Weights stem (.safetensors/.json) instead of the shipped ones."),
    batch_size: int = typer.Option(256, min=1, help="Episodes simulated in parallel (does not change results)."),
    circle_radius: float = typer.Option(4.0, help="Circle crossing radius, m."),
    square_width: float = typer.Option(20.0, help="Square crossing side, m."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Evaluate a policy on fixed seeds; print means with 95% intervals, optionally save them."""
    import math
    from dataclasses import replace

    from policies.base import make_policy
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import CrowdPlacementError, ScenarioConfig
    from twin.eval.runner import evaluate, run_in_folder

    # Every check before any work: arguments, then the output folder, then the policy.
    if world != "kinematic":
        raise typer.BadParameter(f"unknown world {world!r}; available: kinematic", param_hint="--world")
    if scenario not in ("circle", "square"):
        raise typer.BadParameter(f"scenario must be 'circle' or 'square', got {scenario!r}", param_hint="--scenario")
    _check_seed(seed)
    for value, hint in ((circle_radius, "--circle-radius"), (square_width, "--square-width")):
        if not (math.isfinite(value) and value > 0):
            raise typer.BadParameter(f"must be a finite length > 0 m, got {value}", param_hint=hint)
    _check_out(out, overwrite=overwrite, resume=resume)
    options = _policy_options(nfe=nfe, sampler=sampler, checkpoint=checkpoint)
    try:
        if given := _inapplicable_options(policy, options):
            raise ValueError(f"{' and '.join(given)} {'does' if len(given) == 1 else 'do'} not apply to "
                             f"{policy!r}: it is analytic (no function evaluations, nothing sampled)")
        pol = make_policy(policy, **options)
        cfg = WorldConfig(
            scenario=ScenarioConfig(kind=scenario, num_humans=humans, circle_radius_m=circle_radius,
                                    square_width_m=square_width),
            visibility="invisible" if invisible else "visible",
        )
    except (ValueError, TypeError, OSError) as exc:  # bad options or config, missing or damaged checkpoint
        raise typer.BadParameter(str(exc)) from exc
    resolved = {
        "world": world, "policy": policy, **_policy_provenance(pol, options),
        "episodes": episodes, "seed": seed, "world_config": replace(cfg, num_envs=1).to_dict(),
    }
    folder = _open_folder(out, resolved, overwrite=overwrite, resume=resume)
    try:
        if folder is None:
            result = evaluate(pol, cfg, episodes=episodes, seed=seed, batch_size=batch_size, progress=progress)
        else:
            with folder:
                result = run_in_folder(pol, cfg, folder, episodes=episodes, seed=seed, batch_size=batch_size,
                                       progress=progress)
    except CrowdPlacementError as exc:
        raise typer.BadParameter(str(exc), param_hint="--humans") from exc
    except KeyboardInterrupt:
        raise _interrupted(None if folder is None else len(folder.records), episodes, out) from None
    _print_summary(result.summary, title=f"{policy} | {scenario} {humans} humans | "
                   f"{'invisible' if invisible else 'visible'} | {episodes} episodes, seed {seed}")
    if folder is not None:
        console.print(f"wrote {folder.path / 'summary.json'} and {folder.table_path}")


def _uses_function_evaluations(policy: str, options: dict) -> bool:
    """Whether `policy` has an NFE (analytic policies report nfe 0 when built without options)."""
    from policies.base import make_policy

    base = {k: v for k, v in options.items() if k == "checkpoint"}
    return bool(getattr(make_policy(policy, **base), "nfe", 0))


def _inapplicable_options(policy: str, options: dict) -> list[str]:
    """The given --nfe / --sampler (of `options`) when `policy` has no function evaluations, else []."""
    given = [f"--{k}" for k in ("nfe", "sampler") if k in options]
    return given if given and not _uses_function_evaluations(policy, options) else []


def _policy_options(**options) -> dict:
    """The policy options given (--nfe, --sampler, --checkpoint: those not None)."""
    return {k: v for k, v in options.items() if v is not None}


def _policy_provenance(pol, options: dict) -> dict:
    """What a run folder's config records of the policy: its options as given, NFE, sampler, weights."""
    return {"policy_options": {k: str(v) if isinstance(v, Path) else v for k, v in options.items()},
            "nfe": getattr(pol, "nfe", None), "sampler": getattr(pol, "sampler", None),
            "weights_sha256": getattr(pol, "metadata", {}).get("weights_sha256")}


def _check_seed(seed: int) -> None:
    """A seed outside [0, 2**63) is a one-line `--seed` error."""
    from twin.noise import check_seed

    try:
        check_seed(seed)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--seed") from exc


def _check_out(out: Path | None, *, overwrite: bool, resume: bool) -> None:
    """Before any work: --overwrite / --resume need --out, and --out must be a usable run folder."""
    if out is None and (overwrite or resume):
        raise typer.BadParameter("--overwrite and --resume need --out", param_hint="--out")
    if out is not None:
        from twin.eval.run_folder import RunFolderError, check_run_folder

        try:
            check_run_folder(out, overwrite=overwrite, resume=resume)
        except RunFolderError as exc:
            raise typer.BadParameter(str(exc), param_hint="--out") from exc


def _interrupted(saved: int | None, episodes: int, out: Path | None) -> typer.Exit:
    """Says what an interrupted run kept (`saved` episodes in --out; None without it); exit status 130."""
    if out is None:
        console.print("interrupted: nothing saved (no --out)")
    else:
        console.print(f"interrupted: {saved} of {episodes} episodes are saved in {out}; "
                      "the same command with --resume continues")
    return typer.Exit(130)


def _open_folder(out: Path | None, resolved: dict, *, overwrite: bool, resume: bool):
    """The run folder of `--out` (None without it); a refusal is a one-line `--out` error."""
    if out is None:
        return None
    from twin.eval.run_folder import RunFolderError, open_run_folder

    try:
        return open_run_folder(out, resolved, overwrite=overwrite, resume=resume)
    except RunFolderError as exc:
        raise typer.BadParameter(str(exc), param_hint="--out") from exc


#: Help of `--tracker` (validate and render).
TRACKER_HELP = ("Tracker setting NAME=VALUE of the LiDAR perception (a field of twin.perception.tracking."
                "TrackerConfig, e.g. report_occluded_s=2 or gate_m=0.5), repeatable; --perception lidar only.")


def _tracker_config(items: list[str], perception: str) -> tuple:
    """(TrackerConfig, {name: value}) of the `--tracker NAME=VALUE` options; a bad one is a one-line error."""
    from twin.perception.tracking import TrackerConfig
    from twin.validation import config_from_overrides

    if not items:
        return TrackerConfig(), {}
    if perception != "lidar":
        raise typer.BadParameter(f"applies to --perception lidar only (--perception {perception} has no tracker)",
                                 param_hint="--tracker")
    try:
        return config_from_overrides(TrackerConfig, items, "tracker")
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--tracker") from exc


def _print_summary(summary: dict, title: str) -> None:
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("mean", justify="right")
    table.add_column("95% interval", justify="right")
    for key in ("success_rate", "collision_rate", "timeout_rate", "mean_time_to_goal_s", "mean_return",
                "discomfort_frequency", "min_distance_m", "path_length_m"):
        s = summary[key]
        table.add_row(key, f"{s['mean']:.3f}", f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]")
    console.print(table)


@app.command("drive")
def drive_cmd(
    wheels: str = typer.Option("rollers", help="Wheel model: 'rollers' (passive rollers) or 'fast' (capsules)."),
    humans: int = typer.Option(5, min=0, help="Number of ORCA pedestrians."),
    scenario: str = typer.Option("circle", help="'circle' or 'square' crossing."),
    seconds: float = typer.Option(15.0, min=0.1, help="Simulated time, s."),
    seed: int = typer.Option(0, help="Seed (the scene is episode 0 of this seed, as in the kinematic world)."),
    invisible: bool = typer.Option(False, "--invisible/--visible", help="Robot invisible to the pedestrians."),
    video: Path | None = typer.Option(None, help="Write an offscreen MP4 here (MUJOCO_GL=egl or osmesa)."),
    policy: str = typer.Option("straight", help="Registered policy name; 'straight' drives at the goal, no avoidance."),
    device_profile: str = typer.Option("zero", help="Action latency (as `twin validate --device-profile`)."),
) -> None:
    """One closed-loop twin episode (a one-episode `twin validate`), by default straight at the goal."""
    from policies.base import make_policy
    from twin.latency import LatencyModel
    from twin.paths import OutputPathError, check_output_file, check_video_backend

    _check_seed(seed)
    if video is not None:  # before the simulation, not after it
        try:
            check_output_file(video, suffixes=(".mp4",))
            check_video_backend()
        except OutputPathError as exc:
            raise typer.BadParameter(str(exc), param_hint="--video") from exc
    try:
        from twin.world.demo import run_drive
    except RuntimeError as exc:  # mujoco refuses to import with an invalid MUJOCO_GL
        raise typer.BadParameter(f"{exc}; use MUJOCO_GL=egl or MUJOCO_GL=osmesa, or unset it") from exc
    try:
        latency = LatencyModel.parse(device_profile)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--device-profile") from exc
    try:
        pol = make_policy(policy)
    except (ValueError, TypeError, OSError) as exc:
        raise typer.BadParameter(str(exc), param_hint="--policy") from exc
    try:
        summary = run_drive(pol, wheels=wheels, humans=humans, scenario=scenario, seconds=seconds, seed=seed,
                            invisible=invisible, video=video, latency=latency)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    console.print_json(data=summary)


@app.command("tune-gains")
def tune_gains_cmd(
    out: Path = typer.Option(..., help="Gains file to write (JSON). The shipped file only with --overwrite-shipped."),
    trials: int = typer.Option(200, min=1, help="Finished trials the study should hold (a resumed study counts its "
                               "own)."),
    start: Path | None = typer.Option(None, help="Gains file to start from (trial 0); default: the shipped gains."),
    start_gains: str | None = typer.Option(None, help="Starting gains 'kp,ki,kff' instead of a file."),
    reference: Path | None = typer.Option(None, help="Gains no criterion may be worse than (search constraints); "
                                          "default: the shipped gains."),
    no_reference: bool = typer.Option(False, help="No reference constraints: minimise the objective under the caps."),
    holdout_seeds: str = typer.Option("1,2", help="Seeds the report re-scores tuned, start and reference gains on "
                                      "('' for none)."),
    storage: Path | None = typer.Option(None, help="Optuna SQLite file (resumable); default: OUT with .optuna.db."),
    study_name: str = typer.Option("wheel_gains", help="Study name inside the storage."),
    seed: int = typer.Option(0, help="Seeds the sampler, the encoder noise and the crowd episode."),
    wheels: str = typer.Option("rollers", help="Wheel model: 'rollers' or 'fast'."),
    rollers: int = typer.Option(10, help="Rollers per wheel (8-20) for the rollers model."),
    design: list[str] = typer.Option([], help="Rover design override KEY=VALUE (e.g. chassis_mass_kg=20), repeatable."),
    humans: int = typer.Option(5, min=0, max=20, help="Pedestrians in the scored crowd episode."),
    sampler: str = typer.Option("tpe", help="Optuna sampler: 'tpe' or 'gp' (Gaussian process)."),
    timeout: float | None = typer.Option(None, min=1.0, help="Stop the search after this many seconds."),
    plot: Path | None = typer.Option(None, help="Before/after PNG; default: OUT with .png."),
    report: Path | None = typer.Option(None, help="JSON report; default: OUT with .report.json."),
    overwrite_shipped: bool = typer.Option(False, help="Allow OUT to be the shipped "
                                           "assets/rover/controller_gains.json."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Tune the wheel PI gains with Optuna on step responses, a figure-eight and a crowd episode."""
    import sys

    from twin.rover.controller import GAINS_FILE, WheelGains, load_gains
    from twin.rover.tuning import TuningConfig, check_start_in_space, tune, with_design, write_outputs

    try:
        import optuna  # noqa: F401
    except ImportError as exc:
        raise typer.BadParameter("optuna is not installed: pip install 'crowdtwin[tune]'") from exc
    if out.resolve() == GAINS_FILE.resolve() and not overwrite_shipped:
        raise typer.BadParameter(f"{out} is the shipped gains file; pass --overwrite-shipped to replace it",
                                 param_hint="--out")
    plot = out.with_suffix(".png") if plot is None else plot
    report = out.with_suffix(".report.json") if report is None else report
    storage = out.with_suffix(".optuna.db") if storage is None else storage
    for path, hint in ((out, "--out"), (plot, "--plot"), (report, "--report"), (storage, "--storage")):
        _check_writable(path, hint)
    try:
        overrides = {}
        for item in design:
            key, sep, value = item.partition("=")
            if not sep:
                raise ValueError(f"--design takes KEY=VALUE, got {item!r}")
            overrides[key.strip()] = float(value)
        config = TuningConfig(wheels=wheels, num_rollers=rollers, seed=seed, episode_humans=humans, sampler=sampler,
                              design=with_design(TuningConfig().design, overrides))
        if start_gains is not None:
            kp, ki, kff = (float(v) for v in start_gains.split(","))
            begin = WheelGains(kp_nm_s_per_rad=kp, ki_nm_per_rad=ki, kff_nm_s_per_rad=kff)
        else:
            begin = load_gains(start or GAINS_FILE)
        check_start_in_space(config, begin)
        ref_gains = None if no_reference else load_gains(reference or GAINS_FILE)
        holdout = tuple(int(v) for v in holdout_seeds.split(",") if v.strip())
    except (ValueError, TypeError, OSError, KeyError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    url = f"sqlite:///{storage.resolve()}"
    try:
        result = tune(config, begin, reference=ref_gains, trials=trials, storage=url, study_name=study_name,
                      timeout_s=timeout, progress=progress)
    except ValueError as exc:  # a stored study of another configuration
        raise typer.BadParameter(str(exc), param_hint="--storage") from exc
    payload = write_outputs(result, config, out, report, plot, " ".join(["twin", *sys.argv[1:]]), url, study_name,
                            holdout_seeds=holdout)
    table = Table(title=f"gains: trial {result.selected_trial} of {result.trials} ({result.wall_s:.0f} s)"
                  + ("" if result.feasible else " - NO trial met every constraint"))
    table.add_column("criterion")
    for name in ("start", "tuned") + (("reference",) if ref_gains is not None else ()):
        table.add_column(name, justify="right")
    rows = [payload["start"]["score"], payload["tuned"]["score"]]
    if ref_gains is not None:
        rows.append(payload["reference"]["score"])
    for key in ("tracking_error", "overshoot", "settling_time_s", "saturation_fraction", "objective"):
        table.add_row(key, *(f"{r[key]:.4g}" for r in rows))
    console.print(table)
    console.print(f"kp {result.gains.kp_nm_s_per_rad:.4g}, ki {result.gains.ki_nm_per_rad:.4g}, "
                  f"kff {result.gains.kff_nm_s_per_rad:.4g}; wrote {out}, {report}, {plot}")


def _check_writable(path: Path, hint: str) -> None:
    """A one-line error before any work when `path` cannot be written (its folder is created if missing)."""
    import os
    import tempfile

    path = Path(path)
    if path.is_dir():
        raise typer.BadParameter(f"{path} is a folder, not a file", param_hint=hint)
    # Probe by writing: permission bits say little to root, and some folders (/proc) refuse files anyway.
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=".probe_"):
            pass
        if path.exists() and not os.access(path, os.W_OK):
            raise OSError("read-only file")
    except OSError as exc:
        raise typer.BadParameter(f"cannot write {path}: {exc.strerror or exc}", param_hint=hint) from exc


@app.command("validate")
def validate_cmd(
    policy: str = typer.Option("student_flow", help="Registered policy name (see `twin policies`); default the "
                               "shipped flow-matching student (4 network evaluations per action)."),
    scenario: str = typer.Option("circle", help="'circle' or 'square' crossing."),
    humans: int = typer.Option(5, min=0, help="Number of ORCA pedestrians."),
    episodes: int = typer.Option(50, min=1, help="Fixed-seed episodes (episode k is the kinematic world's k)."),
    seed: int = typer.Option(0, help="Seed in [0, 2**63): scenes, visibility, policy noise and latency draws "
                             "are keyed by (seed, episode[, step])."),
    invisible: bool = typer.Option(False, "--invisible/--visible", help="Robot invisible to the pedestrians."),
    perception: str = typer.Option("lidar", help="NavState source: 'lidar' (scan -> detection -> tracking on "
                                   "odometry) or 'ground-truth' (separates perception error from physics error)."),
    wheels: str = typer.Option("rollers", help="'rollers' (10 passive rollers per wheel) or 'fast' (capsules)."),
    device_profile: str = typer.Option("jetson-agx-orin", help="Action latency: 'jetson-agx-orin' (the paper's "
                                       "robot computer), 'zero', 'live' (this machine's measured time) or "
                                       "'fixed:SECONDS'."),
    out: Path | None = typer.Option(None, help="Run folder: config.json, episodes.jsonl (as episodes finish), "
                                    "episodes.csv, provenance.json and summary.json (last)."),
    overwrite: bool = typer.Option(False, help="Replace the results already in --out."),
    resume: bool = typer.Option(False, help="Continue the interrupted run in --out (same config)."),
    nfe: int | None = typer.Option(None, min=1, help="Function evaluations per action (learned policies)."),
    sampler: str | None = typer.Option(None, help="Diffusion sampler of the teacher: 'ddpm' or 'ddim' (ODE)."),
    checkpoint: Path | None = typer.Option(None, help="Weights stem (.safetensors/.json) instead of the shipped ones."),
    runtime: str = typer.Option("auto", help="Inference runtime of the students: 'numpy' (the batch-1 fast path, "
                                "one action per call as on the robot), 'torch', or 'auto' (numpy where the "
                                "policy has it, else its only runtime)."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
    video: Path | None = typer.Option(None, help="MP4 of every episode run, in order (top-down, overlays; "
                                      "see `twin render` for one episode with more options)."),
    rerun: Path | None = typer.Option(None, help="Rerun recording (.rrd) of every episode run."),
    arena: ArenaOption = "open",
    arena_half_size: ArenaHalfSizeOption = 10.0,
    localization: LocalizationOption = True,
    tracker: list[str] = typer.Option([], help=TRACKER_HELP),
    pedestrian_look: PedestrianLookOption = "body",
) -> None:
    """Validate a policy in the MuJoCo twin's closed loop (perception, latency, wheels, physics)."""
    from policies.base import make_policy, policy_options
    from twin.crowd.scenarios import CrowdPlacementError, ScenarioConfig
    from twin.latency import PROFILES, LatencyModel
    from twin.loop import check_scenes, make_estimator, validate
    from twin.provenance import machine_info

    _check_choices((scenario, ("circle", "square"), "--scenario"),
                   (perception, ("ground-truth", "lidar"), "--perception"),
                   (wheels, ("rollers", "fast"), "--wheels"),
                   (runtime, ("auto", "numpy", "torch"), "--runtime"),
                   (arena, ARENAS, "--arena"),
                   (pedestrian_look, PEDESTRIAN_LOOKS, "--pedestrian-look"))
    tracker_cfg, tracker_overrides = _tracker_config(tracker, perception)
    try:
        latency = LatencyModel.parse(device_profile)
    except ValueError as exc:
        raise typer.BadParameter(f"{exc} (profiles: {', '.join(PROFILES)}, fixed as fixed:SECONDS)",
                                 param_hint="--device-profile") from exc
    _check_seed(seed)
    _check_out(out, overwrite=overwrite, resume=resume)
    options = _policy_options(nfe=nfe, sampler=sampler, checkpoint=checkpoint)
    try:
        if "runtime" in policy_options(policy):
            options["runtime"] = "torch" if runtime == "torch" else "numpy"
        elif runtime == "numpy":
            raise ValueError(f"--runtime numpy does not apply to {policy!r}: it has one runtime")
        pol = make_policy(policy, **options)
        if _inapplicable_options(policy, options):
            raise ValueError(f"--nfe/--sampler do not apply to {policy!r}: it is analytic (no function evaluations)")
        cfg = _loop_config(arena, arena_half_size, localization,
                           scenario=ScenarioConfig(kind=scenario, num_humans=humans), robot_visible=not invisible,
                           wheels=wheels, perception=perception, latency=latency, tracker=tracker_cfg,
                           pedestrian_look=pedestrian_look)
        make_estimator(cfg)
    except (ValueError, TypeError, OSError) as exc:  # bad options, missing or damaged checkpoint
        raise typer.BadParameter(str(exc)) from exc
    import sys

    if "torch" in sys.modules:  # the loop runs one action at a time: threads only add contention
        sys.modules["torch"].set_num_threads(1)
    if getattr(pol, "batch_invariant", False):
        # Padding a batch to 16 rows keeps rows bit-identical across batch sizes; the loop's batch is always
        # one scene, so it would only cost time (1 ms of 2.4 per action at 20 humans).
        pol.batch_invariant = False
    try:
        check_scenes(cfg, seed, range(episodes))
    except CrowdPlacementError as exc:
        raise typer.BadParameter(str(exc), param_hint="--humans") from exc
    resolved = {
        "command": "validate", "policy": policy, **_policy_provenance(pol, options),
        "episodes": episodes, "seed": seed, "loop_config": cfg.to_dict(),
    }
    observers = _viz_observers(video, rerun)
    folder = _open_folder(out, resolved, overwrite=overwrite, resume=resume)
    try:
        if folder is None:
            result = validate(pol, cfg, episodes=episodes, seed=seed, progress=progress, observers=observers)
        else:
            with folder:
                result = validate(pol, cfg, episodes=episodes, seed=seed, progress=progress, folder=folder,
                                  observers=observers)
                timers = result.timers.as_dict()
                folder.finish(result.summary, provenance={
                    "machine": machine_info(), "episodes_run": result.episodes_run,
                    "episodes_resumed": episodes - result.episodes_run, "timing": timers,
                    "real_time_factor": timers["sim_s"] / max(timers["total_s"], 1e-9)})
    except KeyboardInterrupt:
        for o in observers:
            o.close()
        raise _interrupted(None if folder is None else len(folder.done), episodes, out) from None
    for o in observers:
        o.close()
    _print_validation(result.summary, title=f"{policy} | twin {wheels} | {perception} | {device_profile} latency | "
                      f"{scenario} {humans} humans | {'invisible' if invisible else 'visible'} | "
                      + (f"walls at {arena_half_size:g} m, localisation {'on' if cfg.localizing else 'off'} | "
                         if arena == "walls" else "")
                      + (f"pedestrians: {pedestrian_look} look | " if pedestrian_look != "body" else "")
                      + _tracker_title(tracker_overrides) + f"{episodes} episodes, seed {seed}")
    if folder is not None:
        console.print(f"wrote {folder.path / 'summary.json'} and {folder.table_path}")


def _check_choices(*checks: tuple) -> None:
    """(value, allowed, option) triples: a value not allowed is a one-line error of its option."""
    for value, allowed, hint in checks:
        if value not in allowed:
            raise typer.BadParameter(f"{value!r} is not one of {', '.join(allowed)}", param_hint=hint)


def _loop_config(arena: str, arena_half_size: float, localization: bool, **fields):
    """The LoopConfig of `fields` in the `--arena` (checked choice) with `--localization`; an arena the
    config refuses (a bad half size, walls too close to the scenario) is an `--arena-half-size` error."""
    from twin.loop import LoopConfig
    from twin.world.arena import ArenaConfig

    try:
        arena_cfg = ArenaConfig(half_size_m=arena_half_size, walls=True) if arena == "walls" else ArenaConfig()
        return LoopConfig(arena=arena_cfg, localization=localization, **fields)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--arena-half-size" if "arena" in str(exc).lower()
                                 else None) from exc


def _tracker_title(overrides: dict) -> str:
    """The `--tracker` overrides as a title part ('' without any)."""
    return f"tracker {', '.join(f'{k}={v}' for k, v in overrides.items())} | " if overrides else ""


def _print_validation(summary: dict, title: str) -> None:
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("mean", justify="right")
    table.add_column("95% interval", justify="right")
    rows = [("success", "success_rate"), ("collision", "collision_rate"), ("timeout", "timeout_rate"),
            ("time to goal, s", "mean_time_to_goal_s"), ("return", "mean_return"),
            ("minimum distance, m", "min_distance_m"), ("personal space < 0.5 m, share of steps",
                                                        "personal_space_share"),
            ("discomfort < 0.2 m, share of steps", "discomfort_frequency"), ("path length, m", "path_length_m"),
            ("jerk RMS, m/s^3", "jerk_rms_m_s3"), ("velocity tracking RMSE, m/s", "velocity_tracking_rmse_m_s"),
            ("action latency mean, s", "latency_mean_s"), ("deadline misses, share of actions", "deadline_miss_rate")]
    rows += [("odometry error at the end, m", "odometry_error_m")]
    if "localization" in summary:
        rows += [("localised error at the end, m", ("localization", "final_error_m")),
                 ("localised error RMSE, m", ("localization", "rmse_m")),
                 ("localised error max per episode, m", ("localization", "max_m"))]
    rows += [(f"perception: {k}", ("perception", k)) for k in summary.get("perception", {})]
    for label, key in rows:
        s = summary[key[0]][key[1]] if isinstance(key, tuple) else summary[key]
        table.add_row(label, f"{s['mean']:.3f}", f"[{s['ci95'][0]:.3f}, {s['ci95'][1]:.3f}]")
    table.add_row("action latency p99 / max, s", f"{summary['latency_p99_s']:.3f} / {summary['latency_max_s']:.3f}",
                  "")
    table.add_row("deadline misses / skipped policy steps",
                  f"{summary['deadline_misses']} / {summary['skipped_policy_steps']}", f"of {summary['actions']} "
                  f"actions, deadline {summary['deadline_s']:g} s")
    if "localization" in summary:
        share = summary["localization"]["status_share"]
        table.add_row("localiser updates by status", ", ".join(f"{k} {v:.3f}" for k, v in share.items()),
                      f"of {summary['localization']['updates']}")
    if summary.get("physics_failures"):
        table.add_row("physics failures", str(summary["physics_failures"]), "")
    console.print(table)


@app.command("render")
def render_cmd(
    out: Path = typer.Option(..., help="MP4 file to write."),
    policy: str = typer.Option("orca", help="Registered policy name (see `twin policies`)."),
    seed: int = typer.Option(0, help="Seed: the episode's scene, noise and latency draws (as in `twin validate`)."),
    episode: int = typer.Option(0, min=0, help="Episode index k of the seed (the kinematic world's episode k)."),
    camera: str = typer.Option("top", help="'top' (top-down over the scene) or 'chase' (behind the rover)."),
    scenario: str = typer.Option("circle", help="'circle' or 'square' crossing."),
    humans: int = typer.Option(5, min=0, help="Number of ORCA pedestrians."),
    invisible: bool = typer.Option(False, "--invisible/--visible", help="Robot invisible to the pedestrians."),
    perception: str = typer.Option("ground-truth", help="NavState source: 'lidar' or 'ground-truth'."),
    wheels: str = typer.Option("rollers", help="'rollers' or 'fast'."),
    device_profile: str = typer.Option("jetson-agx-orin", help="Action latency profile (see `twin validate`)."),
    width: int = typer.Option(640, help="Frame width, pixels (even)."),
    height: int = typer.Option(480, help="Frame height, pixels (even)."),
    every: int = typer.Option(2, min=1, help="Keep every n-th 40 Hz loop frame (2: 20 fps, real time)."),
    overlays: bool = typer.Option(True, help="Draw LiDAR, detections, tracks, goal and velocity arrows."),
    lidar: str = typer.Option("hits", help="LiDAR overlay: 'hits', 'beams' or 'none'."),
    rerun: Path | None = typer.Option(None, help="Also write a rerun recording (.rrd) of the episode here."),
    nfe: int | None = typer.Option(None, min=1, help="Function evaluations per action (learned policies)."),
    checkpoint: Path | None = typer.Option(None, help="Weights stem (.safetensors/.json) instead of the shipped ones."),
    arena: ArenaOption = "open",
    arena_half_size: ArenaHalfSizeOption = 10.0,
    localization: LocalizationOption = True,
    tracker: list[str] = typer.Option([], help=TRACKER_HELP),
    pedestrian_look: PedestrianLookOption = "body",
) -> None:
    """Render one closed-loop episode of a policy in the MuJoCo twin to an MP4 (offscreen, with overlays)."""
    from policies.base import make_policy
    from twin.crowd.scenarios import CrowdPlacementError, ScenarioConfig
    from twin.latency import LatencyModel
    from twin.loop import check_scenes, make_estimator
    from twin.paths import OutputPathError, check_output_file
    from twin.viz.video import GLBackendError, VideoConfig, render_episode, select_backend

    try:
        check_output_file(out, suffixes=(".mp4",))
    except OutputPathError as exc:
        raise typer.BadParameter(str(exc), param_hint="--out") from exc
    if rerun is not None:
        try:
            check_output_file(rerun, suffixes=(".rrd",))
        except OutputPathError as exc:
            raise typer.BadParameter(str(exc), param_hint="--rerun") from exc
    try:
        vconf = VideoConfig(width=width, height=height, camera=camera, every=every, overlays=overlays, lidar=lidar)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--camera" if "camera" in str(exc) else None) from exc
    _check_choices((arena, ARENAS, "--arena"), (pedestrian_look, PEDESTRIAN_LOOKS, "--pedestrian-look"))
    tracker_cfg, _ = _tracker_config(tracker, perception)
    options = _policy_options(nfe=nfe, checkpoint=checkpoint)
    try:
        cfg = _loop_config(arena, arena_half_size, localization,
                           scenario=ScenarioConfig(kind=scenario, num_humans=humans), robot_visible=not invisible,
                           wheels=wheels, perception=perception, latency=LatencyModel.parse(device_profile),
                           tracker=tracker_cfg, pedestrian_look=pedestrian_look)
        make_estimator(cfg)
        pol = make_policy(policy, **options)
        check_scenes(cfg, seed, [episode])
    except CrowdPlacementError as exc:
        raise typer.BadParameter(str(exc), param_hint="--humans") from exc
    except (ValueError, TypeError, OSError) as exc:
        raise typer.BadParameter(str(exc)) from exc
    try:
        backend = select_backend()
    except GLBackendError as exc:
        raise typer.BadParameter(str(exc), param_hint="MUJOCO_GL") from exc
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    observers = []
    if rerun is not None:
        from twin.viz.rerun_log import RerunRecorder

        observers.append(RerunRecorder(rerun))
    record, rec = render_episode(pol, cfg, seed=seed, episode=episode, out=out, config=vconf, observers=observers)
    for o in observers:
        o.close()
    outcome = ("success" if record.success else "collision" if record.collision else "timeout" if record.timeout
               else f"physics failure ({record.physics_failure})")
    console.print(f"{policy} seed {seed} episode {episode}: {outcome} at {record.duration_s:.2f} s; "
                  f"{rec.frames} frames ({width}x{height}, {camera}, {backend}) in {rec.render_s:.1f} s "
                  f"({rec.frames / max(rec.render_s, 1e-9):.1f} fps) -> {out}" + (f", {rerun}" if rerun else ""))


def _viz_observers(video: Path | None, rerun: Path | None) -> list:
    """Video / rerun loop observers for --video / --rerun, their paths and GL checked before any work."""
    from twin.paths import OutputPathError, check_output_file

    observers = []
    if video is not None:
        from twin.viz.video import GLBackendError, VideoRecorder, select_backend

        try:
            check_output_file(video, suffixes=(".mp4",))
            select_backend()
        except (OutputPathError, GLBackendError) as exc:
            raise typer.BadParameter(str(exc), param_hint="--video") from exc
        observers.append(VideoRecorder(video))
    if rerun is not None:
        try:
            check_output_file(rerun, suffixes=(".rrd",))
        except OutputPathError as exc:
            raise typer.BadParameter(str(exc), param_hint="--rerun") from exc
        from twin.viz.rerun_log import RerunRecorder

        observers.append(RerunRecorder(rerun))
    return observers


@app.command("sweep")
def sweep_cmd(
    out: Path = typer.Option(..., help="Sweep folder: sweep.json, cells/, sweep.csv, timing.json, plots/. "
                             "The same command again resumes it."),
    config: Path | None = typer.Option(None, help="TOML/JSON grid (keys as the flags: worlds, policies, scenarios, "
                                       "humans, visibility, wheels, perception, seeds, episodes, device_profile); "
                                       "flags given on the command line override it."),
    worlds: str | None = typer.Option(None, help="Comma list: kinematic (twin eval cells), twin (twin validate)."),
    policies: str | None = typer.Option(None, help="Comma list of registered policies."),
    scenarios: str | None = typer.Option(None, help="Comma list: circle, square."),
    humans: str | None = typer.Option(None, help="Comma list of human counts."),
    visibility: str | None = typer.Option(None, help="Comma list: visible, invisible."),
    wheels: str | None = typer.Option(None, help="Comma list (twin cells): rollers, fast."),
    perception: str | None = typer.Option(None, help="Comma list (twin cells): ground-truth, lidar."),
    seeds: str | None = typer.Option(None, help="Comma list of seeds."),
    episodes: int | None = typer.Option(None, min=1, help="Episodes per cell (default 100)."),
    device_profile: str | None = typer.Option(None, help="Latency profile of twin cells (default jetson-agx-orin)."),
    workers: int = typer.Option(1, min=1, help="Parallel worker processes on this machine."),
    ray_address: str | None = typer.Option(None, help="Run cells as Ray tasks on this cluster (host:port, "
                                           "ray://host:port, or 'local' for a Ray instance started here)."),
    overwrite: bool = typer.Option(False, help="Replace a different sweep already in --out."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Run a grid of evaluations (policies x scenarios x humans x visibility x wheels x perception x seeds)."""
    from twin.eval.sweep import SweepError, SweepGrid, check_ray_address, prepare_folder, run_sweep

    flags = {"worlds": worlds, "policies": policies, "scenarios": scenarios, "humans": humans,
             "visibility": visibility, "wheels": wheels, "perception": perception, "seeds": seeds}
    try:
        data = SweepGrid.from_file(config).to_dict() if config is not None else {}
        for key, value in flags.items():
            if value is not None:
                items = [v.strip() for v in value.split(",") if v.strip()]
                data[key] = [int(v) for v in items] if key in ("humans", "seeds") else items
        if episodes is not None:
            data["episodes"] = episodes
        if device_profile is not None:
            data["device_profile"] = device_profile
        grid = SweepGrid.from_dict(data)
        from policies.base import available_policies
        from twin.latency import LatencyModel

        unknown = [p for p in grid.policies if p not in available_policies()]
        if unknown:
            raise SweepError(f"unknown policies {unknown}; available: {', '.join(available_policies())}")
        if "twin" in grid.worlds:
            LatencyModel.parse(grid.device_profile)
        if ray_address is not None:
            import importlib.util

            if importlib.util.find_spec("ray") is None:
                raise SweepError("--ray-address needs ray: pip install 'crowdtwin[cluster]'")
            check_ray_address(ray_address)
        prepare_folder(out, grid, overwrite)
    except (SweepError, ValueError) as exc:
        raise typer.BadParameter(" ".join(str(exc).split())) from exc
    cells = grid.cells()
    console.print(f"sweep: {len(cells)} cells of {grid.episodes} episodes, {workers} worker(s)"
                  + (f", Ray at {ray_address}" if ray_address else ""))
    from policies.base import make_policy

    result = run_sweep(grid, out, policy_factory=make_policy, workers=workers, ray_address=ray_address,
                       overwrite=overwrite, progress=progress)
    console.print(f"{result.cells_run} cells run, {result.cells_skipped} already done, {result.wall_s:.1f} s; "
                  f"wrote {result.csv_path} and {out / 'plots'}")


@app.command("policies")
def policies_cmd() -> None:
    """List the registered policies."""
    from policies.base import available_policies

    for name in available_policies():
        console.print(name)


if __name__ == "__main__":
    app()
