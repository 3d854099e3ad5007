"""The `twin` command: evaluation runs (and, as they land, twin validation, videos, tuning)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Validate crowd-navigation policies: kinematic CrowdNav world and MuJoCo twin.")
console = Console()


@app.command("eval")
def eval_cmd(
    policy: str = typer.Option("orca", help="Registered policy name (see `twin policies`)."),
    world: str = typer.Option("kinematic", help="World to run in: 'kinematic' (CrowdNav-equivalent)."),
    scenario: str = typer.Option("circle", help="'circle' or 'square' crossing."),
    humans: int = typer.Option(5, min=0, help="Number of humans."),
    invisible: bool = typer.Option(False, "--invisible/--visible", help="Robot invisible to the humans."),
    episodes: int = typer.Option(500, min=1, help="Number of fixed-seed test episodes."),
    seed: int = typer.Option(0, help="Base seed: episode k uses default_rng([seed, k])."),
    out: Path | None = typer.Option(None, help="Write summary.json and episodes.csv here."),
    nfe: int | None = typer.Option(None, min=1, help="Function evaluations per action (learned policies)."),
    sampler: str | None = typer.Option(None, help="Diffusion sampler of the teacher: 'ddpm' or 'ddim' (ODE)."),
    checkpoint: Path | None = typer.Option(None, help="Weights stem (.safetensors/.json) instead of the shipped ones."),
    batch_size: int = typer.Option(256, min=1, help="Episodes simulated in parallel."),
    circle_radius: float = typer.Option(4.0, help="Circle crossing radius, m."),
    square_width: float = typer.Option(20.0, help="Square crossing side, m."),
    progress: bool = typer.Option(True, help="Show a progress bar."),
) -> None:
    """Evaluate a policy on fixed seeds; print means with 95% intervals, optionally save them."""
    from dataclasses import replace

    from policies.base import make_policy
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import CrowdPlacementError, ScenarioConfig
    from twin.eval.runner import evaluate, write_run

    if world != "kinematic":
        raise typer.BadParameter(f"unknown world {world!r}; available: kinematic", param_hint="--world")
    if scenario not in ("circle", "square"):
        raise typer.BadParameter(f"scenario must be 'circle' or 'square', got {scenario!r}", param_hint="--scenario")
    options = {k: v for k, v in (("nfe", nfe), ("sampler", sampler), ("checkpoint", checkpoint)) if v is not None}
    try:
        pol = make_policy(policy, **options)
        cfg = WorldConfig(
            scenario=ScenarioConfig(kind=scenario, num_humans=humans, circle_radius_m=circle_radius,
                                    square_width_m=square_width),
            visibility="invisible" if invisible else "visible",
        )
    except (ValueError, TypeError, OSError) as exc:  # bad options or config, missing or damaged checkpoint
        raise typer.BadParameter(str(exc)) from exc
    try:
        result = evaluate(pol, cfg, episodes=episodes, seed=seed, batch_size=batch_size, progress=progress)
    except CrowdPlacementError as exc:
        raise typer.BadParameter(str(exc), param_hint="--humans") from exc
    resolved = {
        "world": world, "policy": policy,
        "policy_options": {k: str(v) if isinstance(v, Path) else v for k, v in options.items()},
        "nfe": getattr(pol, "nfe", None),
        "episodes": episodes, "seed": seed, "world_config": replace(cfg, num_envs=1).to_dict(),
    }
    _print_summary(result.summary, title=f"{policy} | {scenario} {humans} humans | "
                   f"{'invisible' if invisible else 'visible'} | {episodes} episodes, seed {seed}")
    if out is not None:
        path = write_run(out, result, resolved)
        console.print(f"wrote {path} and {path.parent / 'episodes.csv'}")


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
) -> None:
    """Drive the MuJoCo twin rover to its goal through an ORCA crowd (go-to-goal, no avoidance)."""
    from twin.world.demo import run_drive

    try:
        summary = run_drive(wheels=wheels, humans=humans, scenario=scenario, seconds=seconds, seed=seed,
                            invisible=invisible, video=video)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    console.print_json(data=summary)


@app.command("policies")
def policies_cmd() -> None:
    """List the registered policies."""
    from policies.base import available_policies

    for name in available_policies():
        console.print(name)


if __name__ == "__main__":
    app()
