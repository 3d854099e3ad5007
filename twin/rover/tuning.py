"""Wheel-controller gain tuning: drives scored in the twin (steps, figure-eight, crowd episode), an Optuna search.

Criteria (all lower is better), measured by ``GainRig.score`` in the MuJoCo twin with the rover's
real wheel model, encoders and motor limits:

* ``tracking_error``: RMS of the body-velocity error over RMS of the command, ``v = (vx, vy,
  wz * footprint radius)``, over a figure-eight drive and a go-to-goal episode through an ORCA
  crowd (commands held for the 0.25 s policy period, as a policy sends them); the mean of the two.
* ``overshoot``: the largest wheel-speed overshoot past the target of a step response, as a
  fraction of the step, over four velocity steps from rest (three small ones in the motors'
  linear range, one large one that saturates the torque).
* ``settling_time_s``: the longest time after a step until every wheel stays within
  ``settle_band`` of its target. Wheel speeds are first averaged over one roller pass at the
  target speed (at least ``ripple_filter_s``): the roller model's speed ripples by 1-2 % as
  contacts pass from roller to roller, which no gain can remove and which would otherwise decide
  the overshoot and settling time. A step that never settles scores the hold time.
* ``saturation_fraction``: the fraction of (wheel, 10 ms control step) samples of the
  figure-eight and the episode at which the motor torque sits at its limit (in step responses
  saturation is the physics of a step, not a property of the gains, so it is not counted there).

Objective: ``sum(criterion / scale)`` with the scales of ``TuningConfig`` (what counts as a
"unit of badness" per criterion). Constraints (feasible when every value is <= 0): overshoot <=
``max_overshoot``, saturation <= ``max_saturation``, no physics failure, and, given reference gains
(``twin tune-gains`` uses the shipped ones), no criterion worse than the reference's. The search
(Optuna's TPE sampler with constraints, or the GP sampler) starts with the given gains as trial 0 and
minimises the objective plus ``reference_penalty`` times the reference violations (an exact penalty
that leads it into the thin region that beats the reference everywhere); the selected gains are
the feasible trial of lowest objective, or, when no trial is feasible, the trial of lowest penalised
objective with ``feasible=False`` in the result.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from twin.contracts import Command
from twin.crowd.scenarios import ScenarioConfig, episode_scenario
from twin.rover.controller import WheelController, WheelControllerConfig, WheelGains
from twin.validation import require_positive
from twin.world.calibration import empty_scenario
from twin.world.rover_model import DEFAULT_NUM_ROLLERS, RoverDesign
from twin.world.scene import SceneConfig
from twin.world.twin_world import TwinWorld, TwinWorldConfig

CRITERIA: tuple[str, ...] = ("tracking_error", "overshoot", "settling_time_s", "saturation_fraction")

#: Velocity steps from rest (body frame): three in the linear range, one that saturates the motors.
STEP_COMMANDS: tuple[tuple[str, Command], ...] = (
    ("forward_0.3", Command(vx=0.3, vy=0.0, wz=0.0)),
    ("sideways_0.3", Command(vx=0.0, vy=0.3, wz=0.0)),
    ("rotation_1.0", Command(vx=0.0, vy=0.0, wz=1.0)),
    ("forward_0.8", Command(vx=0.8, vy=0.0, wz=0.0)),
)


_positive = require_positive


def _range(obj, name: str, low_min: float = 0.0) -> None:
    value = getattr(obj, name)
    if not (len(value) == 2 and math.isfinite(value[0]) and math.isfinite(value[1])
            and low_min <= value[0] < value[1]):
        raise ValueError(f"{type(obj).__name__}.{name} must be (low, high) with {low_min} <= low < high, got {value!r}")


@dataclass(frozen=True, kw_only=True)
class TuningConfig:
    """What the gains are scored on, how the criteria combine, and the search space."""

    wheels: str = "rollers"
    num_rollers: int = DEFAULT_NUM_ROLLERS
    design: RoverDesign = RoverDesign()
    #: Seeds the encoder noise, the crowd episode (episode 0 of this seed) and the sampler.
    seed: int = 0
    step_hold_s: float = 0.8
    settle_band: float = 0.05
    ripple_filter_s: float = 0.025
    figure_eight_s: float = 12.0
    figure_eight_speed_mps: float = 0.6
    #: Yaw rate of each loop of the figure-eight (rad/s): one loop takes 2 pi / rate.
    figure_eight_yaw_rate_rad_s: float = 1.2
    episode_humans: int = 5
    episode_s: float = 12.0
    episode_speed_mps: float = 1.0
    policy_period_s: float = 0.25
    control_step_s: float = 0.01
    scale_tracking: float = 0.05
    scale_overshoot: float = 0.05
    scale_settling_s: float = 0.2
    scale_saturation: float = 0.05
    max_overshoot: float = 0.25
    max_saturation: float = 0.25
    kp_range: tuple[float, float] = (0.05, 5.0)  # N m s / rad, searched on a log scale
    ki_range: tuple[float, float] = (0.5, 300.0)  # N m / rad, log scale
    kff_range: tuple[float, float] = (0.0, 0.2)  # N m s / rad, linear
    #: With reference gains, the sampler minimises ``objective + reference_penalty * sum of the positive
    #: reference violations`` (an exact penalty, in objective units): without it the search settles where
    #: the objective is lowest even when that region is slightly worse than the reference on one criterion,
    #: and the region that beats the reference on every criterion is thin. Selection is unchanged: the
    #: feasible trial of lowest (unpenalised) objective. 0 turns the penalty off.
    reference_penalty: float = 100.0
    #: Optuna sampler: 'tpe' (cheap proposals) or 'gp' (Gaussian process with constrained expected
    #: improvement: fewer trials, but several CPU seconds per proposal after ~50 trials).
    sampler: str = "tpe"

    def __post_init__(self) -> None:
        _positive(self, "step_hold_s", "settle_band", "ripple_filter_s", "figure_eight_s", "figure_eight_speed_mps",
                  "figure_eight_yaw_rate_rad_s", "episode_s", "episode_speed_mps", "policy_period_s",
                  "control_step_s", "scale_tracking", "scale_overshoot", "scale_settling_s", "scale_saturation",
                  "max_overshoot", "max_saturation")
        if not (math.isfinite(self.reference_penalty) and self.reference_penalty >= 0.0):
            raise ValueError(f"TuningConfig.reference_penalty must be >= 0, got {self.reference_penalty!r}")
        if not (isinstance(self.episode_humans, int) and 0 <= self.episode_humans <= 20):
            raise ValueError(f"TuningConfig.episode_humans must be an int in 0..20, got {self.episode_humans!r}")
        if self.sampler not in ("gp", "tpe"):
            raise ValueError(f"TuningConfig.sampler must be 'gp' or 'tpe', got {self.sampler!r}")
        _range(self, "kp_range", 1e-9)
        _range(self, "ki_range", 1e-9)
        _range(self, "kff_range", 0.0)
        SceneConfig(wheels=self.wheels, num_rollers=self.num_rollers, design=self.design)  # validates those

    def to_dict(self) -> dict:
        return json.loads(json.dumps(asdict(self)))

    def digest(self) -> str:
        """Short hash of everything that changes a score: a resumed study must have the same one."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


@dataclass(frozen=True, kw_only=True)
class GainScore:
    """The criteria of one set of gains (see the module docstring) and their combination."""

    tracking_error: float
    overshoot: float
    settling_time_s: float
    saturation_fraction: float
    objective: float
    physics_failure: str | None = None
    details: dict = field(default_factory=dict)

    def criteria(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in CRITERIA}

    def as_dict(self) -> dict:
        return asdict(self)

    def no_worse_than(self, other: GainScore) -> bool:
        return all(getattr(self, c) <= getattr(other, c) for c in CRITERIA)


def objective_value(config: TuningConfig, tracking: float, overshoot: float, settling: float,
                    saturation: float) -> float:
    return (tracking / config.scale_tracking + overshoot / config.scale_overshoot
            + settling / config.scale_settling_s + saturation / config.scale_saturation)


class GainRig:
    """One twin world per study (compiled once); each scoring swaps in a controller with the trial's gains."""

    def __init__(self, config: TuningConfig):
        self.config = config
        scene = SceneConfig(wheels=config.wheels, num_rollers=config.num_rollers, design=config.design)
        self.world = TwinWorld(TwinWorldConfig(scene=scene, step_s=config.control_step_s))
        self.physics_dt_s = scene.physics_dt_s
        self.footprint_m = config.design.footprint_radius_m
        if config.episode_humans:
            scenario = ScenarioConfig(kind="circle", num_humans=config.episode_humans)
            self.episode = episode_scenario(scenario, config.seed, 0)
        else:
            self.episode = empty_scenario()

    def controller_config(self, gains: WheelGains) -> WheelControllerConfig:
        design = self.config.design
        return WheelControllerConfig(gains=gains, torque_limit_nm=design.motor_torque_limit_nm,
                                     speed_limit_rad_s=design.motor_speed_limit_rad_s)

    def _use(self, gains: WheelGains) -> None:
        world = self.world
        # The world reads its controller on every step; replacing it is cheaper than recompiling the scene.
        world.controller = WheelController(self.controller_config(gains), self.physics_dt_s, world.config.encoder)

    def score(self, gains: WheelGains, record: bool = False) -> tuple[GainScore, dict | None]:
        """Score `gains`; with `record`, also return the traces (for plots)."""
        self._use(gains)
        traces: dict = {}
        try:
            steps = [self._step_response(name, cmd, traces if record else None) for name, cmd in STEP_COMMANDS]
            eight = self._figure_eight(traces if record else None)
            episode = self._episode(traces if record else None)
        except _PhysicsFailed as exc:
            big = 1e3
            return GainScore(tracking_error=big, overshoot=big, settling_time_s=big, saturation_fraction=1.0,
                             objective=math.inf, physics_failure=str(exc)), None
        c = self.config
        tracking = 0.5 * (eight["tracking_error"] + episode["tracking_error"])
        overshoot = max(s["overshoot"] for s in steps)
        settling = max(s["settling_time_s"] for s in steps)
        sat_steps = eight["saturated_wheel_steps"] + episode["saturated_wheel_steps"]
        saturation = sat_steps / (eight["wheel_steps"] + episode["wheel_steps"])
        details = {"steps": steps, "figure_eight": eight, "episode": episode}
        score = GainScore(
            tracking_error=tracking, overshoot=overshoot, settling_time_s=settling, saturation_fraction=saturation,
            objective=objective_value(c, tracking, overshoot, settling, saturation), details=details,
        )
        return score, (traces if record else None)

    # -- drives ---------------------------------------------------------------------------------------------

    def _step(self, command: Command, duration_s: float | None = None):
        out = self.world.step(command, duration_s)
        if out.failure is not None:
            raise _PhysicsFailed(out.failure.cause)
        return out

    def _step_response(self, name: str, command: Command, traces: dict | None) -> dict:
        world, c, dt = self.world, self.config, self.physics_dt_s
        world.reset(empty_scenario(), seed=c.seed)
        target = world._ik @ np.array([command.vx, command.vy, command.wz])
        target = np.clip(target, -c.design.motor_speed_limit_rad_s, c.design.motor_speed_limit_rad_s)
        n = round(c.step_hold_s / dt)
        speeds = np.empty((n, 4))
        torques = np.empty((n, 4))
        for k in range(n):
            out = self._step(command, dt)
            speeds[k] = out.truth.wheel_speeds_rad_s
            torques[k] = out.truth.wheel_torques_nm
        # Wheel speed as a fraction of its target; a causal moving average removes the roller ripple.
        rel = speeds / target
        # One roller pass at the target speed (2 pi / (rollers * |w|)) averages the ripple's fundamental out.
        period = c.ripple_filter_s
        if c.wheels == "rollers":
            period = max(period, 2.0 * math.pi / (c.num_rollers * float(np.mean(np.abs(target)))))
        width = max(1, round(period / dt))
        kernel = np.ones(width) / width
        smooth = np.stack([np.convolve(rel[:, i], kernel)[:n] for i in range(4)], axis=1)
        smooth[: width - 1] = np.cumsum(rel, axis=0)[: width - 1] / np.arange(1, width)[:, None]
        overshoot = max(0.0, float(smooth.max() - 1.0))
        outside = np.flatnonzero(np.any(np.abs(smooth - 1.0) > c.settle_band, axis=1))
        settling = c.step_hold_s if len(outside) and outside[-1] == n - 1 else (
            float((outside[-1] + 1) * dt) if len(outside) else 0.0)
        if traces is not None:
            traces[f"step_{name}"] = {"time_s": (np.arange(n) + 1) * dt, "relative_speed": smooth.mean(axis=1),
                                      "torque_nm": np.abs(torques).max(axis=1)}
        return {"name": name, "overshoot": overshoot, "settling_time_s": settling}

    def _velocity_drive(self, key: str, scenario, commands, traces: dict | None) -> dict:
        """Run `commands(k, out)` each control step; tracking and saturation statistics."""
        world, c = self.world, self.config
        out = world.reset(scenario, seed=c.seed)
        limit = c.design.motor_torque_limit_nm * (1.0 - 1e-6)
        scale = np.array([1.0, 1.0, self.footprint_m])
        err2 = ref2 = 0.0
        saturated = 0
        rows = []
        k = 0
        while True:
            command = commands(k, out)
            if command is None:
                break
            out = self._step(command)
            want = np.array([command.vx, command.vy, command.wz]) * scale
            got = out.truth.robot_vel_robot * scale
            err2 += float(np.sum((got - want) ** 2))
            ref2 += float(np.sum(want ** 2))
            saturated += int(np.count_nonzero(np.abs(out.truth.wheel_torques_nm) >= limit))
            if traces is not None:
                rows.append([out.truth.time_s, *want, *got, float(np.abs(out.truth.wheel_torques_nm).max())])
            k += 1
        if traces is not None:
            a = np.array(rows)
            traces[key] = {"time_s": a[:, 0], "command": a[:, 1:4], "achieved": a[:, 4:7], "torque_nm": a[:, 7]}
        return {"tracking_error": math.sqrt(err2 / max(ref2, 1e-12)), "saturated_wheel_steps": saturated,
                "wheel_steps": 4 * k}

    def _figure_eight(self, traces: dict | None) -> dict:
        c = self.config
        n = round(c.figure_eight_s / c.control_step_s)
        w = c.figure_eight_yaw_rate_rad_s
        ramp_s = 0.5

        def commands(k: int, _out):
            if k >= n:
                return None
            t = k * c.control_step_s
            gain = min(1.0, t / ramp_s)  # from rest, as a base would start
            # Left loop then right loop (smoothed sign of a square wave), with some sideways motion.
            turn = math.tanh(4.0 * math.sin(0.5 * w * t))
            return Command(vx=gain * c.figure_eight_speed_mps, vy=gain * 0.25 * c.figure_eight_speed_mps
                           * math.sin(w * t), wz=gain * w * turn)

        return self._velocity_drive("figure_eight", empty_scenario(), commands, traces)

    def _episode(self, traces: dict | None) -> dict:
        from twin.world.demo import go_to_goal

        c, sc = self.config, self.episode
        n = round(c.episode_s / c.control_step_s)
        hold = max(1, round(c.policy_period_s / c.control_step_s))
        state = {"command": None}

        def commands(k: int, out):
            if k >= n or np.linalg.norm(out.truth.robot_pose_world[:2] - sc.robot_goal) < 0.05:
                return None
            if k % hold == 0:  # a policy decides every policy period and holds its command
                state["command"] = go_to_goal(out.truth.robot_pose_world, sc.robot_goal, c.episode_speed_mps)
            return state["command"]

        return self._velocity_drive("episode", sc, commands, traces)


class _PhysicsFailed(RuntimeError):
    pass


# -- search -------------------------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class TuningResult:
    """Selected gains and their score, the starting and reference gains' scores, the study's bookkeeping."""

    gains: WheelGains
    score: GainScore
    start_gains: WheelGains
    start_score: GainScore
    reference_gains: WheelGains | None
    reference_score: GainScore | None
    #: True when the selected trial meets every constraint (caps, and no criterion worse than the reference).
    feasible: bool
    trials: int
    trials_run_now: int
    selected_trial: int
    wall_s: float
    history: list[dict]


def _gains_of(params: dict) -> WheelGains:
    return WheelGains(kp_nm_s_per_rad=float(params["kp"]), ki_nm_per_rad=float(params["ki"]),
                      kff_nm_s_per_rad=float(params["kff"]))


def _params_of(gains: WheelGains) -> dict:
    return {"kp": gains.kp_nm_s_per_rad, "ki": gains.ki_nm_per_rad, "kff": gains.kff_nm_s_per_rad}


def check_start_in_space(config: TuningConfig, gains: WheelGains) -> None:
    """The starting gains must lie in the search space (Optuna enqueues them as trial 0)."""
    for name, value, (low, high) in (("kp", gains.kp_nm_s_per_rad, config.kp_range),
                                     ("ki", gains.ki_nm_per_rad, config.ki_range),
                                     ("kff", gains.kff_nm_s_per_rad, config.kff_range)):
        if not (low <= value <= high):
            raise ValueError(f"starting gain {name}={value} lies outside the search range [{low}, {high}]")


def constraint_values(config: TuningConfig, score: GainScore, reference: GainScore | None) -> dict[str, float]:
    """Optuna constraints of a score (feasible when every value <= 0): the caps, no physics failure, and,
    with a reference, each criterion no worse than the reference's (in units of its objective scale)."""
    out = {"overshoot_cap": score.overshoot - config.max_overshoot,
           "saturation_cap": score.saturation_fraction - config.max_saturation,
           "physics_failure": 1.0 if score.physics_failure is not None else -1.0}
    if reference is not None:
        scales = {"tracking_error": config.scale_tracking, "overshoot": config.scale_overshoot,
                  "settling_time_s": config.scale_settling_s, "saturation_fraction": config.scale_saturation}
        for c in CRITERIA:
            out[f"{c}_vs_reference"] = (getattr(score, c) - getattr(reference, c)) / scales[c]
    return out


def grouped_constraints(constraints: dict[str, float]) -> dict[str, float]:
    """The sampler's view: the caps as one value and the reference as one (the worst of each group), so a
    GP sampler fits two constraint models instead of seven; feasibility is the same."""
    out = {"caps": max(v for k, v in constraints.items() if not k.endswith("_vs_reference"))}
    ref = [v for k, v in constraints.items() if k.endswith("_vs_reference")]
    if ref:
        out["reference"] = max(ref)
    return out


def _constraints(trial) -> tuple[float, ...]:
    return tuple(trial.user_attrs.get("sampler_constraints", {"missing": 1.0}).values())


def tune(
    config: TuningConfig,
    start: WheelGains,
    *,
    reference: WheelGains | None = None,
    trials: int = 150,
    storage: str | None = None,
    study_name: str = "wheel_gains",
    timeout_s: float | None = None,
    progress: bool = True,
) -> TuningResult:
    """Search the gains with Optuna's TPE sampler (seeded) until the study holds `trials` finished trials.

    Trial 0 is `start`. With `reference` (e.g. the shipped gains) every criterion no worse than
    the reference's is a constraint, so the selected gains (the feasible trial of lowest objective)
    beat or match the reference on each criterion; when no trial is feasible the lowest objective
    is returned with ``feasible=False``. `storage` (e.g. ``sqlite:///study.db``) makes the study
    resumable: rerunning with the same storage and name continues it (config, start and reference
    must match the stored ones). The sampler is seeded with ``config.seed`` plus the number of
    stored trials, so a resumed run does not replay the proposals of the first.
    """
    import optuna  # optional dependency: the `tune` extra
    import torch

    torch.set_num_threads(1)  # the GP sampler's torch work: one core
    check_start_in_space(config, start)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    t0 = time.perf_counter()
    study = optuna.create_study(study_name=study_name, storage=storage, direction="minimize", load_if_exists=True)
    identity = {"config_digest": config.digest(), "start_gains": asdict(start),
                "reference_gains": None if reference is None else asdict(reference)}
    if "config_digest" not in study.user_attrs:
        for key, value in {**identity, "config": config.to_dict()}.items():
            study.set_user_attr(key, value)
    else:
        for key, value in identity.items():
            if study.user_attrs.get(key) != value:
                what = {"config_digest": "another tuning configuration", "start_gains": "other starting gains",
                        "reference_gains": "other reference gains"}[key]
                raise ValueError(f"study {study_name!r} in {storage} was made with {what} "
                                 f"({study.user_attrs.get(key)} != {value}); use another --study-name or storage")
    finished = [t for t in study.trials if t.state.is_finished()]
    # Optuna >= 5 takes constraints from the trial itself; older versions from constraints_func.
    new_api = hasattr(optuna.trial.Trial, "set_constraint")
    seed = config.seed + len(finished)
    import warnings

    warnings.filterwarnings("ignore", message=".*constraints_func.*", category=FutureWarning)
    if config.sampler == "gp":
        study.sampler = optuna.samplers.GPSampler(seed=seed, n_startup_trials=10, deterministic_objective=True,
                                                  constraints_func=_constraints)
    else:
        study.sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=15,
                                                   constraints_func=None if new_api else _constraints)
    if not study.trials:
        study.enqueue_trial(_params_of(start))
    rig = GainRig(config)
    ref_score = rig.score(reference)[0] if reference is not None else None

    def objective(trial) -> float:
        params = {
            "kp": trial.suggest_float("kp", *config.kp_range, log=True),
            "ki": trial.suggest_float("ki", *config.ki_range, log=True),
            "kff": trial.suggest_float("kff", *config.kff_range),
        }
        score, _ = rig.score(_gains_of(params))
        constraints = constraint_values(config, score, ref_score)
        trial.set_user_attr("criteria", score.criteria())
        trial.set_user_attr("physics_failure", score.physics_failure)
        trial.set_user_attr("constraints", constraints)
        grouped = grouped_constraints(constraints)
        trial.set_user_attr("sampler_constraints", grouped)
        if new_api and config.sampler == "tpe":
            for key, value in grouped.items():
                trial.set_constraint(key, value)
        if score.physics_failure is not None:
            return 1e6
        return score.objective + config.reference_penalty * sum(
            max(0.0, v) for k, v in constraints.items() if k.endswith("_vs_reference"))

    remaining = max(0, trials - len(finished))
    run_now = 0
    if remaining:
        bar = _progress_bar(progress, remaining)
        try:
            study.optimize(objective, n_trials=remaining, timeout=timeout_s, callbacks=[lambda *_: bar.update(1)],
                           gc_after_trial=False)
            run_now = sum(t.state.is_finished() for t in study.trials) - len(finished)
        finally:
            bar.close()
    return _select(study, start, reference, ref_score, rig, run_now, time.perf_counter() - t0)


def _progress_bar(enabled: bool, total: int):
    from tqdm import tqdm

    return tqdm(total=total, desc="tuning gains", unit="trial", disable=not enabled)


def _select(study, start: WheelGains, reference: WheelGains | None, ref_score: GainScore | None, rig: GainRig,
            run_now: int, wall_s: float) -> TuningResult:
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done or min(t.number for t in done) != 0:
        raise RuntimeError("the study's trial 0 (the starting gains) did not complete")

    def feasible(t) -> bool:
        return all(v <= 0 for v in t.user_attrs["constraints"].values())

    ok = [t for t in done if feasible(t)]
    best = min(ok or done, key=lambda t: (t.value, t.number))
    gains = _gains_of(best.params)
    # Re-score with the same rig: the scores are deterministic, and the re-run gives the details.
    score, _ = rig.score(gains)
    start_score, _ = rig.score(start)
    history = [{"trial": t.number, "value": t.value, **t.params, **t.user_attrs["criteria"], "feasible": feasible(t)}
               for t in done]
    return TuningResult(gains=gains, score=score, start_gains=start, start_score=start_score,
                        reference_gains=reference, reference_score=ref_score, feasible=bool(ok), trials=len(done),
                        trials_run_now=run_now, selected_trial=best.number, wall_s=wall_s, history=history)


# -- report ---------------------------------------------------------------------------------------------------

def plot_before_after(config: TuningConfig, before: WheelGains, after: WheelGains, path: Path,
                      history: list[dict] | None = None, labels: tuple[str, str] = ("before", "after")) -> None:
    """Step responses, figure-eight tracking, torques and (optionally) the search history in one PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rig = GainRig(config)
    runs = [(labels[0], before, *rig.score(before, record=True)), (labels[1], after, *rig.score(after, record=True))]
    fig, axes = plt.subplots(2, 3, figsize=(15, 8))
    colors = ("tab:red", "tab:blue")
    for (label, gains, score, traces), color in zip(runs, colors, strict=True):
        if traces is None:
            continue
        tag = (f"{label}: kp {gains.kp_nm_s_per_rad:.3g}, ki {gains.ki_nm_per_rad:.3g}, "
               f"kff {gains.kff_nm_s_per_rad:.3g} (J={score.objective:.2f})")
        for name, style in (("forward_0.3", "-"), ("rotation_1.0", ":"), ("forward_0.8", "--")):
            tr = traces[f"step_{name}"]
            axes[0, 0].plot(tr["time_s"], tr["relative_speed"], style, color=color,
                            label=f"{label} {name}" if name != "forward_0.3" else tag)
        tr = traces["step_forward_0.8"]
        axes[1, 0].plot(tr["time_s"], tr["torque_nm"], color=color, label=label)
        tr = traces["figure_eight"]
        axes[0, 1].plot(tr["time_s"], tr["achieved"][:, 2] / rig.footprint_m, color=color, label=f"{label} achieved")
        axes[1, 1].plot(tr["time_s"], np.linalg.norm(tr["achieved"] - tr["command"], axis=1), color=color,
                        label=f"{label} (tracking {score.details['figure_eight']['tracking_error']:.3f})")
        tr = traces["episode"]
        axes[0, 2].plot(tr["time_s"], np.linalg.norm(tr["achieved"] - tr["command"], axis=1), color=color,
                        label=f"{label} (tracking {score.details['episode']['tracking_error']:.3f})")
    tr = runs[1][3]["figure_eight"] if runs[1][3] else None
    if tr is not None:
        axes[0, 1].plot(tr["time_s"], tr["command"][:, 2] / rig.footprint_m, "k--", lw=0.8, label="command")
    axes[0, 0].axhspan(1 - config.settle_band, 1 + config.settle_band, color="0.9")
    axes[0, 0].set(title="step responses (mean wheel speed / target, filtered)", xlabel="time (s)")
    axes[1, 0].axhline(config.design.motor_torque_limit_nm, color="k", lw=0.8)
    axes[1, 0].set(title="largest wheel torque, 0.8 m/s step", xlabel="time (s)", ylabel="N m")
    axes[0, 1].set(title="figure-eight yaw rate", xlabel="time (s)", ylabel="rad/s")
    axes[1, 1].set(title="figure-eight velocity error |v - v_cmd|", xlabel="time (s)", ylabel="m/s (yaw as rim speed)")
    axes[0, 2].set(title="crowd episode velocity error (commands held 0.25 s)", xlabel="time (s)")
    if history:
        values = np.array([h["value"] for h in history], dtype=float)
        trial = np.array([h["trial"] for h in history])
        ok = values < 1e5
        axes[1, 2].plot(trial[ok], values[ok], ".", color="0.6", label="trial")
        axes[1, 2].plot(trial[ok], np.minimum.accumulate(values[ok]), color="k", label="best so far")
        axes[1, 2].set_yscale("log")
        axes[1, 2].set(title="search history (objective + reference penalty)", xlabel="trial")
    else:
        axes[1, 2].axis("off")
    for ax in axes.flat:
        if ax.has_data():
            ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def with_design(design: RoverDesign, overrides: dict[str, float]) -> RoverDesign:
    """`design` with numeric fields replaced (e.g. ``{"chassis_mass_kg": 20}``); unknown names are errors."""
    fields = {k: v for k, v in RoverDesign.__dataclass_fields__.items() if v.type in ("float", float)}
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"unknown rover design field(s) {unknown}; numeric fields: {sorted(fields)}")
    return replace(design, **{k: float(v) for k, v in overrides.items()})


def _commit() -> str | None:
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def write_outputs(result: TuningResult, config: TuningConfig, out: Path, report: Path, plot: Path | None,
                  command: str, storage: str | None, study_name: str, holdout_seeds: tuple[int, ...] = ()) -> dict:
    """Write the gains file (provenance inside), a JSON report and the before/after plot; return the report."""
    from twin.eval.runner import machine_info
    from twin.rover.controller import save_gains

    def compare(score: GainScore, ref: GainScore) -> dict:
        return {
            "no_worse_on_every_criterion": score.no_worse_than(ref),
            "better_objective": score.objective < ref.objective,
            "ratio": {c: (getattr(score, c) / getattr(ref, c) if getattr(ref, c) else None) for c in CRITERIA},
        }

    payload = {
        "command": command, "commit": _commit(), "config": config.to_dict(), "config_digest": config.digest(),
        "storage": storage, "study_name": study_name, "trials": result.trials, "trials_run_now": result.trials_run_now,
        "selected_trial": result.selected_trial, "feasible": result.feasible, "wall_s": result.wall_s,
        "start": {"gains": asdict(result.start_gains), "score": result.start_score.as_dict()},
        "tuned": {"gains": asdict(result.gains), "score": result.score.as_dict()},
        "tuned_vs_start": compare(result.score, result.start_score),
        "machine": machine_info(),
    }
    if result.reference_gains is not None:
        payload["reference"] = {"gains": asdict(result.reference_gains), "score": result.reference_score.as_dict()}
        payload["tuned_vs_reference"] = compare(result.score, result.reference_score)
    # The same comparison on seeds the search never saw (other encoder noise, another crowd episode):
    # differences below the spread between seeds are not improvements.
    holdout = {}
    for s in holdout_seeds:
        rig = GainRig(replace(config, seed=s))
        row = {"tuned": rig.score(result.gains)[0], "start": rig.score(result.start_gains)[0]}
        if result.reference_gains is not None:
            row["reference"] = rig.score(result.reference_gains)[0]
        holdout[str(s)] = {k: {**v.criteria(), "objective": v.objective} for k, v in row.items()}
        if "reference" in row:
            holdout[str(s)]["tuned_vs_reference"] = compare(row["tuned"], row["reference"])
    if holdout:
        payload["holdout_seeds"] = holdout
    provenance = {
        "source": "twin tune-gains", "command": command, "commit": payload["commit"], "config_digest": config.digest(),
        "wheels": config.wheels, "num_rollers": config.num_rollers, "trials": result.trials,
        "selected_trial": result.selected_trial, "criteria": result.score.criteria(),
        "objective": result.score.objective,
        "start_gains": asdict(result.start_gains), "start_criteria": result.start_score.criteria(),
        "report": str(report),
    }
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    save_gains(result.gains, Path(out), provenance)
    Path(report).parent.mkdir(parents=True, exist_ok=True)
    Path(report).write_text(json.dumps({**payload, "history": result.history}, indent=2) + "\n")
    if plot is not None:
        plot_before_after(config, result.start_gains, result.gains, plot, result.history,
                          labels=("start", "tuned"))
    return payload
