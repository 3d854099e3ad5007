"""Train the QSM diffusion teacher in the batched kinematic world (one readable cleanrl-style script).

Phases, each resumable after a kill (``--out-dir`` holds resume.safetensors/.json + replay.npz):

1. ``demos``   ORCA (CrowdNav's ORCA robot) drives ``demo_episodes`` episodes; n-step
               transitions fill the replay buffer.
2. ``bc``      diffusion behaviour cloning of the demonstrations (denoising loss).
3. ``critic``  TD3 twin critic fitted on the demonstrations, next actions from the BC policy
               (10-step DDIM + clipped noise), fast target updates (tau 0.02).
4. ``online``  online QSM in batched environments: DDPM-100 actions plus Gaussian exploration noise
               (0.1, decaying to 0), n-step TD3 critic with LayerNorm Q heads, actor regressed onto
               eps - c * grad Qbar / RMS (the denoising/BC term kept), an EMA of the actor's weights
               evaluated on fixed seeds and shipped, checkpoints, until ``--max-minutes`` of wall-clock.

The defaults are the shipped teacher's recipe; it was trained with (the flags spelled out)::

    python scripts/train_teacher.py --max-minutes 55 --critic-layernorm --actor-ema 0.9995 \
        --explore-noise 0.1 --explore-noise-final 0.0 --out-dir runs/teacher_ln --ship runs/teacher_ln/shipped

A smoke run (seconds): ``python scripts/train_teacher.py --smoke --out-dir runs/teacher_smoke``.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from policies.action_space import from_velocity, project, to_velocity
from policies.checkpoint import load_checkpoint, pack, save_checkpoint, unpack
from policies.nets import EncoderConfig, state_arrays, state_tensors
from policies.teacher.diffusion import Schedule
from policies.teacher.model import Actor, TeacherConfig, TwinCritic
from policies.teacher.policy import TeacherPolicy, sample_actions
from policies.teacher.qsm import (
    RunningRMS,
    bc_loss,
    critic_loss,
    next_actions,
    qsm_actor_loss,
    soft_update,
)
from policies.teacher.replay import NStepAccumulator, ReplayBuffer
from policies.training.worlds import CrowdCell, WorldMix, parse_cells

PHASES = ("demos", "bc", "critic", "online", "done")


@dataclass
class Args:
    """Arguments of a teacher training run (``--field-name value`` on the command line)."""

    seed: int = 0
    """master seed; every random stream is spawned from it"""
    out_dir: str = "runs/teacher"
    """run folder: metrics CSVs, checkpoints, resume state"""
    ship: str = ""
    """if set, the stem (e.g. policies/checkpoints/teacher_qsm) to write the final teacher to"""
    resume: bool = True
    """continue from out_dir/resume.* when present"""
    max_minutes: float = 55.0
    """wall-clock budget of the whole run (all phases, all resumed segments), minutes"""
    smoke: bool = False
    """tiny sizes that finish in seconds (tests)"""

    # world
    scenario: str = "circle"
    """training scenario kind: circle or square"""
    num_humans: int = 5
    """humans per training scene"""
    visibility: str = "mixed"
    """robot visibility of online episodes: visible, invisible or mixed (each episode 50/50)"""
    demo_visibility: str = "mixed"
    """robot visibility of the ORCA demonstration episodes"""
    num_envs: int = 32
    """parallel environments of online collection (with --mix: the sum of the cells' envs, set from it)"""
    demo_envs: int = 64
    """parallel environments of the ORCA demonstrations"""
    mix: str = ""
    """crowd mix of the online and demonstration worlds: comma-separated kind:humans:envs cells stepped side
    by side (e.g. circle:5:4,square:30:4; the demonstrations scale each cell's envs by demo_envs / num_envs);
    empty: one world of scenario, num_humans and num_envs"""
    max_humans: int = 0
    """human slots every training observation is padded to (0: the largest crowd of the mix)"""
    init_actor: str = ""
    """warm start: teacher checkpoint stem whose actor weights and architecture replace the initial actor
    (pass --bc-updates 0 to skip behaviour cloning)"""

    # data
    demo_episodes: int = 2000
    """ORCA demonstration episodes (paper: 2,000)"""
    buffer_size: int = 1_000_000
    """replay capacity, transitions"""
    n_step: int = 5
    """n of the n-step returns"""
    batch_size: int = 256
    """minibatch size of every update"""

    # warm start
    bc_updates: int = 8000
    """diffusion behaviour-cloning updates on the demonstrations"""
    critic_updates: int = 8000
    """critic pre-training updates on the demonstrations"""
    critic_pretrain_tau: float = 0.02
    """target-network rate while pre-training the critic"""

    # online QSM
    updates_per_step: int = 2
    """gradient updates (critic + actor) per vector environment step"""
    learning_starts_steps: int = 0
    """online vector steps collected before online updates begin"""
    actor_starts_updates: int = 0
    """online updates that fit the critic alone before the actor's updates begin (a critic warm-up on the
    policy's own data, e.g. after --init-actor)"""
    actor_lr: float = 3e-4
    """actor Adam learning rate (taken from the command line also when resuming)"""
    critic_lr: float = 3e-4
    """critic Adam learning rate (taken from the command line also when resuming)"""
    lr_final_frac: float = 1.0
    """both learning rates decay linearly to this fraction at the end of the budget, starting where
    this invocation's online phase starts (1: constant)"""
    tau: float = 0.005
    """target-network rate online"""
    q_coef: float = 2.0
    """c of the actor target eps - c * grad Qbar / RMS"""
    bc_coef: float = 1.0
    """weight of the denoising (behaviour-cloning) term in the actor target"""
    rms_decay: float = 0.99
    """decay of the running RMS of grad Qbar"""
    target_ddim_steps: int = 10
    """DDIM steps of the critic's next action"""
    target_noise: float = 0.1
    """std of the TD3 target smoothing noise (normalised action units)"""
    target_noise_clip: float = 0.2
    """clip of the TD3 target smoothing noise"""
    collect_nfe: int = 100
    """DDPM steps of the behaviour policy online"""
    explore_noise: float = 0.1
    """std of Gaussian noise added to the behaviour actions online (normalised units, then projected
    onto the action domain); the noisy action is what the world executes and the buffer stores"""
    explore_noise_final: float = 0.0
    """std at the end of the budget, linear from explore_noise (negative: constant explore_noise)"""
    grad_clip: float = 10.0
    """global gradient-norm clip of both optimisers"""
    critic_layernorm: bool = True
    """LayerNorm in the critic's Q heads (TeacherConfig.critic_layernorm)"""
    actor_ema: float = 0.9995
    """decay of an exponential moving average of the actor's weights, updated after every online actor
    update; when > 0 the periodic evaluations, the selection and the shipped weights use the average
    (collection keeps the live actor). 0: off"""
    action_space: str = "disk"
    """action domain of the networks and samplers (policies.action_space): disk or box_clip (legacy)"""

    # logging, evaluation, checkpoints
    log_every_s: float = 30.0
    """seconds between rows of metrics.csv"""
    eval_every_minutes: float = 5.0
    """minutes between evaluations on fixed seeds"""
    eval_episodes: int = 150
    """episodes per visibility of each periodic evaluation"""
    eval_seed: int = 100_000
    """first seed of the periodic evaluations (distinct from the 500 test seeds)"""
    eval_cells: str = ""
    """cells of the periodic evaluations, comma-separated kind:humans (empty: scenario:num_humans); the
    selection score is the mean success over cells and visibilities"""
    final_eval_cells: str = ""
    """cells of the final (shipped) evaluation, comma-separated kind:humans (empty: scenario:num_humans)"""
    checkpoint_every_minutes: float = 5.0
    """minutes between resume checkpoints"""
    final_eval_episodes: int = 500
    """episodes per visibility of the final evaluation written into the shipped JSON"""
    final_eval_seed: int = 0
    """first seed of the final evaluation (the test seeds)"""

    teacher: dict = field(default_factory=dict)
    """(internal) teacher architecture, filled from TeacherConfig()"""

    def __post_init__(self) -> None:
        for name in ("visibility", "demo_visibility"):
            if getattr(self, name) not in ("visible", "invisible", "mixed"):
                raise ValueError(f"Args.{name} must be visible, invisible or mixed, got {getattr(self, name)!r}")
        from policies.action_space import check_action_space

        check_action_space(self.action_space)
        if not self.explore_noise >= 0.0:
            raise ValueError(f"Args.explore_noise must be >= 0, got {self.explore_noise}")
        if self.scenario not in ("circle", "square"):
            raise ValueError(f"Args.scenario must be circle or square, got {self.scenario!r}")
        for name in ("mix", "eval_cells", "final_eval_cells"):
            if getattr(self, name):
                parse_cells(getattr(self, name))  # a bad spec fails here, before any work
        if self.mix and sum(c.num_envs for c in parse_cells(self.mix)) != self.num_envs:
            self.num_envs = sum(c.num_envs for c in parse_cells(self.mix))
        if self.max_humans < 0 or (self.mix and 0 < self.max_humans < self.most_humans()):
            raise ValueError(f"Args.max_humans must be 0 or >= the mix's largest crowd, got {self.max_humans}")
        if self.smoke:
            self.demo_episodes = min(self.demo_episodes, 8)
            self.demo_envs = min(self.demo_envs, 8)
            self.num_envs = min(self.num_envs, 4)
            self.bc_updates = min(self.bc_updates, 20)
            self.critic_updates = min(self.critic_updates, 20)
            self.batch_size = min(self.batch_size, 32)
            self.buffer_size = min(self.buffer_size, 5000)
            self.collect_nfe = min(self.collect_nfe, 5)
            self.eval_episodes = min(self.eval_episodes, 4)
            self.final_eval_episodes = min(self.final_eval_episodes, 4)
            self.max_minutes = min(self.max_minutes, 0.15)
            self.eval_every_minutes = min(self.eval_every_minutes, 0.05)
            self.checkpoint_every_minutes = min(self.checkpoint_every_minutes, 0.05)
            self.log_every_s = min(self.log_every_s, 1.0)
            if not self.teacher:
                self.teacher = TeacherConfig(
                    actor_encoder=EncoderConfig(human_hidden=16, attention_hidden=16, feature_dim=16, embed_dim=32),
                    critic_encoder=EncoderConfig(human_hidden=16, attention_hidden=16, feature_dim=16, embed_dim=32),
                    actor_hidden=(32, 32), critic_hidden=(32, 32), time_embed_dim=8,
                    critic_layernorm=self.critic_layernorm,
                ).to_dict()
        if not self.teacher and self.init_actor:
            from policies.checkpoint import read_metadata

            self.teacher = {**read_metadata(self.init_actor)["teacher_config"], "critic_layernorm": self.critic_layernorm}
        if not self.teacher:
            self.teacher = TeacherConfig(critic_layernorm=self.critic_layernorm).to_dict()

    def most_humans(self) -> int:
        """Human slots of the training observations and the replay buffer."""
        if self.max_humans:
            return self.max_humans
        return max(c.num_humans for c in parse_cells(self.mix)) if self.mix else self.num_humans

    def cells(self, spec: str) -> tuple[CrowdCell, ...]:
        """Evaluation cells of `spec` (default: the training scenario)."""
        return parse_cells(spec) if spec else (CrowdCell(kind=self.scenario, num_humans=self.num_humans),)


def parse_args(argv: list[str]) -> Args:
    """``--name value`` / ``--flag`` / ``--no-flag`` parsing of the Args dataclass fields."""
    kwargs: dict = {}
    fields = {f.name: f for f in dataclasses.fields(Args) if f.name != "teacher"}
    i = 0
    while i < len(argv):
        arg = argv[i]
        if arg in ("-h", "--help"):
            for f in dataclasses.fields(Args):
                print(f"--{f.name.replace('_', '-'):28s} {f.default!r}")
            raise SystemExit(0)
        if not arg.startswith("--"):
            raise SystemExit(f"unexpected argument {arg!r}")
        name = arg[2:].replace("-", "_")
        if name.startswith("no_") and name[3:] in fields and fields[name[3:]].type in (bool, "bool"):
            kwargs[name[3:]] = False
            i += 1
            continue
        if name not in fields:
            raise SystemExit(f"unknown argument {arg!r}")
        typ = fields[name].type
        if typ in (bool, "bool"):
            kwargs[name] = True
            i += 1
            continue
        value = argv[i + 1]
        kwargs[name] = {"int": int, "float": float, "str": str}.get(typ, str)(value) if isinstance(typ, str) \
            else typ(value)
        i += 2
    return Args(**kwargs)


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent.parent).stdout.strip()
    except (subprocess.CalledProcessError, FileNotFoundError):
        return "unknown"


def make_world(args: Args, visibility: str, num_envs: int, num_humans: int | None = None, kind: str | None = None):
    if args.mix:
        scale = num_envs / args.num_envs
        cells = tuple(dataclasses.replace(c, num_envs=max(1, round(c.num_envs * scale))) for c in parse_cells(args.mix))
        return WorldMix(cells, visibility=visibility, max_humans=args.most_humans())
    from twin.crowd.kinematic import KinematicWorld, WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    scenario = ScenarioConfig(kind=kind or args.scenario, num_humans=num_humans or args.num_humans)
    return KinematicWorld(WorldConfig(scenario=scenario, visibility=visibility, num_envs=num_envs, autoreset=True))


def eval_config(kind: str, num_humans: int, visibility: str, num_envs: int):
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    return WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=num_humans), visibility=visibility,
                       num_envs=num_envs, autoreset=True)


def step_discount(v_pref: np.ndarray) -> np.ndarray:
    """CrowdNav's per-step discount gamma^(dt * v_pref) with gamma 0.9, dt 0.25 s."""
    return 0.9 ** (0.25 * np.asarray(v_pref, dtype=np.float64))


def evaluate_teacher(actor: Actor, *, kind: str, num_humans: int, visibility: str, episodes: int, seed: int,
                     nfe: int = 100, sampler: str = "ddpm", progress: bool = False,
                     action_space: str = "disk") -> dict:
    """Summary dict of the lead's fixed-seed evaluation for the current actor."""
    from twin.eval.runner import evaluate

    was_training = actor.training
    policy = TeacherPolicy(actor, nfe=nfe, sampler=sampler, action_space=action_space)
    cfg = eval_config(kind, num_humans, visibility, min(episodes, 100))
    result = evaluate(policy, cfg, episodes=episodes, seed=seed, progress=progress)
    actor.train(was_training)
    return result.summary


class Trainer:
    """All state of a run: networks, optimisers, buffer, RNG streams, counters."""

    def __init__(self, args: Args, argv: list[str]) -> None:
        self.args = args
        self.argv = argv
        self.out = Path(args.out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.config = TeacherConfig.from_dict(args.teacher)
        self.schedule = Schedule(self.config.schedule)
        self.actor = Actor(self.config)
        if args.init_actor:
            from policies.teacher.policy import actor_from_tensors

            self.actor.load_state_dict(actor_from_tensors(load_checkpoint(args.init_actor)[0], self.config).state_dict())
        self.critic = TwinCritic(self.config)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=args.actor_lr)
        self.ema_actor = copy.deepcopy(self.actor).requires_grad_(False) if args.actor_ema > 0.0 else None
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=args.critic_lr)
        self.rms = RunningRMS(args.rms_decay)
        self.buffer: ReplayBuffer | None = None
        seeds = np.random.SeedSequence(args.seed).spawn(4)
        self.np_sample = np.random.default_rng(seeds[0])  # minibatch indices
        self.np_world = np.random.default_rng(seeds[1])  # world reset seeds
        self.torch_loss = torch.Generator().manual_seed(int(seeds[2].generate_state(1)[0]))  # loss noise
        self.torch_act = torch.Generator().manual_seed(int(seeds[3].generate_state(1)[0]))  # action noise
        self.phase = "demos"
        self.phase_updates = 0
        self.updates = 0
        self.env_steps = 0
        self.episodes = 0
        self.demo_transitions = 0
        self.elapsed_before = 0.0
        self.segment_start = time.monotonic()
        self.last_eval_min = 0.0
        self.last_ckpt_min = 0.0
        self.best_score: float | None = None
        self.recent: list[tuple[str, bool, bool, float]] = []  # (visibility, success, collision, time)
        self.loss_acc: dict[str, list[float]] = {}
        self.last_log = 0.0
        self.commands: list[str] = []
        self.git_commit = git_commit()  # of the code that trains, not of whatever HEAD is at ship time
        self.tensorboard = open_tensorboard(self.out)

    def set_lr(self, factor: float) -> None:
        for opt, lr in ((self.actor_opt, self.args.actor_lr), (self.critic_opt, self.args.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = lr * factor

    def command(self) -> str:
        return "python " + " ".join(shlex.quote(a) for a in ["scripts/train_teacher.py", *self.argv])

    # time -------------------------------------------------------------------------------------
    def minutes(self) -> float:
        return (self.elapsed_before + time.monotonic() - self.segment_start) / 60.0

    def out_of_time(self) -> bool:
        return self.minutes() >= self.args.max_minutes

    # resume -----------------------------------------------------------------------------------
    def save_resume(self) -> None:
        tree, tensors = pack({
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "target_critic": self.target_critic.state_dict(), "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(), "torch_loss": self.torch_loss.get_state(),
            **({"ema_actor": self.ema_actor.state_dict()} if self.ema_actor is not None else {}),
            "torch_act": self.torch_act.get_state(),
        })
        meta = {
            "tree": tree, "phase": self.phase, "phase_updates": self.phase_updates, "updates": self.updates,
            "env_steps": self.env_steps, "episodes": self.episodes, "demo_transitions": self.demo_transitions,
            "elapsed_s": self.minutes() * 60.0, "last_eval_min": self.last_eval_min, "best_score": self.best_score,
            "rms": self.rms.state_dict(), "np_sample": self.np_sample.bit_generator.state,
            "np_world": self.np_world.bit_generator.state, "args": dataclasses.asdict(self.args),
            "commands": self.commands,
        }
        if self.buffer is not None:
            self.buffer.save(self.out / "replay.npz")
        save_checkpoint(self.out / "resume", tensors, meta)
        self.last_ckpt_min = self.minutes()

    def load_resume(self) -> bool:
        if not (self.out / "resume.json").is_file():
            return False
        tensors, meta = load_checkpoint(self.out / "resume")
        state = unpack(meta["tree"], tensors)
        self.actor.load_state_dict(state["actor"])
        if self.ema_actor is not None:
            self.ema_actor.load_state_dict(state.get("ema_actor", state["actor"]))
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.torch_loss.set_state(state["torch_loss"])
        self.torch_act.set_state(state["torch_act"])
        for name in ("phase", "phase_updates", "updates", "env_steps", "episodes", "demo_transitions",
                     "last_eval_min", "best_score"):
            setattr(self, name, meta[name])
        self.elapsed_before = float(meta["elapsed_s"])
        self.segment_start = time.monotonic()
        self.last_ckpt_min = self.minutes()
        self.rms.load_state_dict(meta["rms"])
        self.np_sample.bit_generator.state = meta["np_sample"]
        self.np_world.bit_generator.state = meta["np_world"]
        self.commands = list(meta.get("commands", []))
        self.set_lr(1.0)
        if (self.out / "replay.npz").is_file():
            self._ensure_buffer(self.args.most_humans())
            self.buffer.load(self.out / "replay.npz")
        return True

    def _ensure_buffer(self, max_humans: int) -> None:
        if self.buffer is None:
            self.buffer = ReplayBuffer(self.args.buffer_size, max_humans)

    def maybe_checkpoint(self) -> None:
        if self.minutes() - self.last_ckpt_min >= self.args.checkpoint_every_minutes:
            self.save_resume()

    # logging ----------------------------------------------------------------------------------
    def log_loss(self, **values: float) -> None:
        for k, v in values.items():
            self.loss_acc.setdefault(k, []).append(float(v))

    def write_metrics(self, force: bool = False) -> dict | None:
        now = time.monotonic()
        if not force and now - self.last_log < self.args.log_every_s:
            return None
        self.last_log = now
        row = {"minutes": round(self.minutes(), 3), "phase": self.phase, "updates": self.updates,
               "env_steps": self.env_steps, "episodes": self.episodes, "buffer": len(self.buffer or [])}
        for vis in ("visible", "invisible"):
            recs = [r for r in self.recent if r[0] == vis]
            row[f"train_success_{vis}"] = round(float(np.mean([r[1] for r in recs])), 4) if recs else ""
            row[f"train_collision_{vis}"] = round(float(np.mean([r[2] for r in recs])), 4) if recs else ""
        succ_times = [r[3] for r in self.recent if r[1]]
        row["train_time_to_goal_s"] = round(float(np.mean(succ_times)), 3) if succ_times else ""
        for k, v in self.loss_acc.items():
            row[k] = round(float(np.mean(v)), 6)
        self.loss_acc = {}
        self.recent = self.recent[-400:]
        self._append_csv(self.out / "metrics.csv", row)
        self._log_tensorboard("train", row)
        return row

    def _log_tensorboard(self, prefix: str, row: dict) -> None:
        if self.tensorboard is None:
            return
        for k, v in row.items():
            if isinstance(v, (int, float)) and k != "updates":
                self.tensorboard.add_scalar(f"{prefix}/{k}", v, global_step=int(row.get("updates", self.updates)))
        self.tensorboard.flush()

    @staticmethod
    def _append_csv(path: Path, row: dict) -> None:
        new = not path.is_file()
        if not new:
            with open(path) as f:
                header = f.readline().strip().split(",")
            if any(k not in header for k in row):
                # Columns appear as phases start: rewrite the file with the union of columns.
                with open(path) as f:
                    old = list(csv.DictReader(f))
                header = header + [k for k in row if k not in header]
                with open(path, "w", newline="") as f:
                    w = csv.DictWriter(f, fieldnames=header)
                    w.writeheader()
                    w.writerows(old)
        else:
            header = list(row)
        with open(path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=header)
            if new:
                w.writeheader()
            w.writerow(row)

    def record_episodes(self, episodes, visibility_of) -> None:
        for rec in episodes:
            self.episodes += 1
            vis = visibility_of(rec)
            self.recent.append((vis, bool(rec.success), bool(rec.collision),
                                float(rec.time_to_goal_s) if rec.success else float("nan")))

    # phases -----------------------------------------------------------------------------------
    def collect_demos(self) -> None:
        from policies.base import make_policy

        args = self.args
        world = make_world(args, args.demo_visibility, args.demo_envs)
        orca = make_policy("orca")
        obs = world.reset(seed=int(self.np_world.integers(2**31)))
        self._ensure_buffer(obs.max_humans)
        acc = NStepAccumulator(obs.batch_size, args.n_step)
        done_episodes = 0
        while done_episodes < args.demo_episodes:
            a_world = np.asarray(orca.act(obs), dtype=np.float64)
            a_norm = from_velocity(a_world, obs.v_pref, obs.goal_heading, args.action_space)
            obs, done_episodes = self._env_step(world, acc, obs, a_world, a_norm, done_episodes)
        self.demo_transitions = len(self.buffer)
        self.phase, self.phase_updates = "bc", 0

    def _env_step(self, world, acc, obs, a_world, a_norm, done_episodes):
        state = state_arrays(obs)
        next_obs, reward, terminated, truncated, info = world.step(a_world)
        final = state_arrays(info["final_obs"])
        a_stored = project(np.asarray(a_norm, dtype=np.float32), self.args.action_space)
        batch = acc.step(state, a_stored, reward, step_discount(obs.v_pref), terminated,
                         truncated, state_arrays(next_obs), final)
        if batch is not None:
            self.buffer.add(batch)
        self.env_steps += len(reward)
        episodes = info.get("episodes", [])
        self.record_episodes(episodes, lambda r: getattr(r, "visibility", None) or
                             ("visible" if getattr(r, "robot_visible", True) else "invisible"))
        return next_obs, done_episodes + len(episodes)

    def _batch(self, limit: int | None = None) -> dict:
        return self.buffer.sample(self.args.batch_size, self.np_sample, limit=limit).tensors()

    def _step_opt(self, opt: torch.optim.Optimizer, module: torch.nn.Module, loss: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), self.args.grad_clip)
        opt.step()

    def train_bc(self, pbar) -> None:
        while self.phase_updates < self.args.bc_updates and not self.out_of_time():
            b = self._batch(limit=self.demo_transitions)
            loss = bc_loss(self.actor, self.schedule, b["s"], b["a"], self.torch_loss)
            self._step_opt(self.actor_opt, self.actor, loss)
            self.phase_updates += 1
            self.updates += 1
            self.log_loss(bc_loss=loss.item())
            self._tick(pbar)
        if self.phase_updates >= self.args.bc_updates:
            self.phase, self.phase_updates = "critic", 0

    def critic_update(self, b: dict, tau: float) -> float:
        a = self.args
        next_a = next_actions(self.actor, self.schedule, b["next_s"], num_steps=a.target_ddim_steps,
                              noise_std=a.target_noise, noise_clip=a.target_noise_clip, generator=self.torch_loss,
                              space=a.action_space)
        loss, q1 = critic_loss(self.critic, self.target_critic, b["s"], b["a"], b["ret"], b["discount"],
                               b["next_s"], next_a)
        self._step_opt(self.critic_opt, self.critic, loss)
        soft_update(self.target_critic, self.critic, tau)
        self.log_loss(critic_loss=loss.item(), q_mean=float(q1.mean()))
        return loss.item()

    def train_critic(self, pbar) -> None:
        while self.phase_updates < self.args.critic_updates and not self.out_of_time():
            self.critic_update(self._batch(limit=self.demo_transitions), self.args.critic_pretrain_tau)
            self.phase_updates += 1
            self.updates += 1
            self._tick(pbar)
        if self.phase_updates >= self.args.critic_updates:
            self.target_critic.load_state_dict(self.critic.state_dict())
            if self.ema_actor is not None:
                self.ema_actor.load_state_dict(self.actor.state_dict())  # the average starts from the BC actor
            self.phase, self.phase_updates = "online", 0

    def actor_update(self, b: dict) -> None:
        loss, info = qsm_actor_loss(self.actor, self.critic, self.schedule, b["s"], b["a"], self.rms,
                                    q_coef=self.args.q_coef, bc_coef=self.args.bc_coef, generator=self.torch_loss)
        self._step_opt(self.actor_opt, self.actor, loss)
        if self.ema_actor is not None:
            soft_update(self.ema_actor, self.actor, 1.0 - self.args.actor_ema)
        self.log_loss(actor_loss=info.loss, grad_rms=info.grad_rms, target_shift=info.target_shift)

    def train_online(self, pbar) -> None:
        args = self.args
        world = make_world(args, args.visibility, args.num_envs)
        obs = world.reset(seed=int(self.np_world.integers(2**31)))
        acc = NStepAccumulator(obs.batch_size, args.n_step)
        steps = 0
        t_collect = t_update = 0.0
        start_min = self.minutes()
        while not self.out_of_time():
            progress = self.budget_progress(start_min)
            if args.lr_final_frac != 1.0:
                self.set_lr(1.0 - (1.0 - args.lr_final_frac) * progress)
            t0 = time.monotonic()
            s = state_tensors(obs)
            noise = torch.randn((obs.batch_size, args.collect_nfe, 2), generator=self.torch_act)
            a_norm = sample_actions(self.actor, self.schedule, s, noise, nfe=args.collect_nfe, sampler="ddpm",
                                    space=args.action_space).numpy()
            sigma = self.explore_std(progress)
            if sigma > 0.0:
                jitter = torch.randn((obs.batch_size, 2), generator=self.torch_act).numpy() * sigma
                a_norm = project(a_norm + jitter.astype(np.float32), args.action_space)
            a_world = to_velocity(a_norm, obs.v_pref, obs.goal_heading, args.action_space)
            obs, _ = self._env_step(world, acc, obs, a_world, a_norm, 0)
            steps += 1
            t1 = time.monotonic()
            if steps > args.learning_starts_steps:
                for _ in range(args.updates_per_step):
                    b = self._batch()
                    self.critic_update(b, args.tau)
                    if self.phase_updates >= args.actor_starts_updates:
                        self.actor_update(b)
                    self.updates += 1
                    self.phase_updates += 1
            t2 = time.monotonic()
            t_collect += t1 - t0
            t_update += t2 - t1
            self.log_loss(collect_ms=1000 * (t1 - t0), update_ms=1000 * (t2 - t1) / max(args.updates_per_step, 1),
                          explore_std=sigma)
            self._tick(pbar)
            if self.minutes() - self.last_eval_min >= args.eval_every_minutes:
                self.periodic_eval()

    @property
    def shipped_actor(self) -> Actor:
        """The actor that is evaluated, selected and shipped: the weight average when actor_ema > 0."""
        return self.ema_actor if self.ema_actor is not None else self.actor

    def budget_progress(self, start_min: float) -> float:
        """Fraction in [0, 1] of the budget left at `start_min` (this invocation's online start) used so far."""
        done = (self.minutes() - start_min) / max(self.args.max_minutes - start_min, 1e-9)
        return min(max(done, 0.0), 1.0)

    def explore_std(self, progress: float) -> float:
        """Exploration noise std at budget `progress`: explore_noise, linear to explore_noise_final."""
        a = self.args
        if a.explore_noise_final < 0.0:
            return a.explore_noise
        return a.explore_noise + (a.explore_noise_final - a.explore_noise) * progress

    # evaluation and checkpoints -----------------------------------------------------------------
    def periodic_eval(self) -> dict:
        args = self.args
        t0 = time.monotonic()
        row: dict = {"minutes": round(self.minutes(), 3), "updates": self.updates, "episodes": self.episodes,
                     "env_steps": self.env_steps}
        cells = args.cells(args.eval_cells)
        for vis in ("visible", "invisible"):
            per_cell = []
            for cell in cells:
                summ = evaluate_teacher(self.shipped_actor, kind=cell.kind, num_humans=cell.num_humans,
                                        visibility=vis, episodes=args.eval_episodes, seed=args.eval_seed,
                                        action_space=args.action_space)
                per_cell.append(summ)
                if len(cells) > 1:
                    row[f"success_{cell.name}_{vis}"] = summ["success_rate"]["mean"]
                    row[f"collision_{cell.name}_{vis}"] = summ["collision_rate"]["mean"]
            # With several cells the unsuffixed columns are means over the cells.
            row[f"success_{vis}"] = float(np.mean([m["success_rate"]["mean"] for m in per_cell]))
            row[f"collision_{vis}"] = float(np.mean([m["collision_rate"]["mean"] for m in per_cell]))
            row[f"timeout_{vis}"] = float(np.mean([m["timeout_rate"]["mean"] for m in per_cell]))
            times = [m["mean_time_to_goal_s"]["mean"] if isinstance(m["mean_time_to_goal_s"], dict)
                     else m["mean_time_to_goal_s"] for m in per_cell]
            times = [float(t) for t in times if np.isfinite(float(t))]
            row[f"time_to_goal_{vis}"] = float(np.mean(times)) if times else float("nan")
        row["eval_s"] = round(time.monotonic() - t0, 1)
        self._append_csv(self.out / "eval.csv", row)
        self._log_tensorboard("eval", row)
        score = 0.5 * (row["success_visible"] + row["success_invisible"])
        times = [float(row[f"time_to_goal_{v}"]) for v in ("visible", "invisible")]
        times = [t for t in times if np.isfinite(t)]
        score = score - 1e-3 * (float(np.mean(times)) if times else 25.0)  # ties broken by speed
        if self.best_score is None or score > self.best_score:
            self.best_score = score
            self.save_teacher(self.out / "teacher_best", extra={"periodic_eval": row})
        self.save_teacher(self.out / "teacher_last", extra={"periodic_eval": row})
        self.last_eval_min = self.minutes()
        self.save_resume()
        tqdm_write(f"eval @ {row['minutes']:.1f} min: " + ", ".join(
            f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        return row

    def teacher_metadata(self) -> dict:
        from policies.nets import FEATURE_SCALE, ROBOT_SCALE

        return {
            "policy": "teacher_qsm",
            "teacher_config": self.config.to_dict(),
            "normalisation": {
                "joint_feature_scale": list(FEATURE_SCALE), "robot_feature_scale": list(ROBOT_SCALE),
                "action_space": self.args.action_space,
                "action": ("goal-frame velocity divided by v_pref, projected onto the unit disk"
                           if self.args.action_space == "disk" else
                           "goal-frame velocity divided by v_pref, clipped to the box [-1, 1]^2"),
            },
            "command": self.command(),
            "commands": self.commands,
            "git_commit": self.git_commit,
            "training": {
                "wall_clock_minutes": round(self.minutes(), 2), "updates": self.updates,
                "env_steps": self.env_steps, "episodes": self.episodes, "demo_episodes": self.args.demo_episodes,
                "demo_transitions": self.demo_transitions, "phase": self.phase,
                "args": {k: v for k, v in dataclasses.asdict(self.args).items() if k != "teacher"},
                "torch": torch.__version__,
            },
        }

    def save_teacher(self, stem: Path, extra: dict | None = None) -> None:
        tensors = {f"actor.{k}": v for k, v in self.shipped_actor.state_dict().items()}
        meta = self.teacher_metadata()
        meta.update(extra or {})
        save_checkpoint(stem, tensors, meta)

    def _tick(self, pbar) -> None:
        if pbar is not None:
            pbar.n = round(self.minutes() * 60.0, 1)
            pbar.set_postfix_str(f"{self.phase} upd={self.updates} ep={self.episodes}", refresh=False)
            pbar.update(0)
        row = self.write_metrics()
        if row is not None and pbar is not None:
            keys = [k for k in ("train_success_visible", "train_success_invisible", "bc_loss", "critic_loss",
                                "q_mean", "actor_loss", "collect_ms", "update_ms") if k in row and row[k] != ""]
            pbar.write(f"[{row['minutes']:.1f} min {row['phase']}] " + " ".join(f"{k}={row[k]}" for k in keys))
        self.maybe_checkpoint()


def open_tensorboard(out: Path):
    """A TensorBoard SummaryWriter under out/tensorboard when the tensorboard package is installed, else None
    (metrics.csv and eval.csv are always written)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(out / "tensorboard"))


def tqdm_write(msg: str) -> None:
    from tqdm import tqdm

    tqdm.write(msg)


def final_evaluation(actor: Actor, args: Args) -> dict:
    """The shipped numbers: each final evaluation cell (default: the training scenario), visible and
    invisible, NFE 100."""
    out = {}
    for cell in args.cells(args.final_eval_cells):
        for vis in ("visible", "invisible"):
            out[f"{cell.kind}_{cell.num_humans}_{vis}_nfe100_ddpm"] = {
                "episodes": args.final_eval_episodes, "seed": args.final_eval_seed,
                **evaluate_teacher(actor, kind=cell.kind, num_humans=cell.num_humans, visibility=vis,
                                   episodes=args.final_eval_episodes, seed=args.final_eval_seed, progress=True,
                                   action_space=args.action_space),
            }
    return out


def main(argv: list[str]) -> None:
    from tqdm import tqdm

    torch.set_num_threads(1)
    args = parse_args(argv)
    trainer = Trainer(args, argv)
    if args.resume and trainer.load_resume():
        tqdm.write(f"resumed {args.out_dir} in phase {trainer.phase} at {trainer.minutes():.1f} min")
    trainer.commands.append(f"{trainer.command()}  # started at {trainer.minutes():.2f} training minutes")
    (trainer.out / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2) + "\n")
    pbar = tqdm(total=round(args.max_minutes * 60.0, 1), unit="s", desc="teacher", mininterval=2.0)
    if trainer.phase == "demos":
        trainer.collect_demos()
        trainer.write_metrics(force=True)
        trainer.save_resume()
    if trainer.phase == "bc":
        trainer.train_bc(pbar)
        trainer.write_metrics(force=True)
        trainer.save_resume()
    if trainer.phase == "critic":
        trainer.train_critic(pbar)
        trainer.write_metrics(force=True)
        trainer.save_resume()
    if trainer.phase == "online":
        orca_reference(args, trainer.out / "eval_orca.csv")
        trainer.periodic_eval()
        trainer.train_online(pbar)
        trainer.periodic_eval()
        trainer.phase = "done"
    trainer.write_metrics(force=True)
    trainer.save_resume()
    pbar.close()
    trainer.save_teacher(trainer.out / "teacher_final")
    plot_learning_curve(trainer.out / "eval.csv", trainer.out / "learning_curve.png")
    if args.ship:
        ship(trainer, args)


def orca_reference(args: Args, path: Path) -> None:
    """ORCA's success on the periodic evaluation's cells and seeds (once per run folder), for comparison."""
    from policies.base import make_policy
    from twin.eval.runner import evaluate

    if path.is_file():
        return
    rows = []
    for cell in args.cells(args.eval_cells):
        for vis in ("visible", "invisible"):
            summ = evaluate(make_policy("orca"), eval_config(cell.kind, cell.num_humans, vis, min(args.eval_episodes, 100)),
                            episodes=args.eval_episodes, seed=args.eval_seed, progress=False).summary
            rows.append({"cell": cell.name, "visibility": vis, "episodes": args.eval_episodes, "seed": args.eval_seed,
                         "success": summ["success_rate"]["mean"], "collision": summ["collision_rate"]["mean"]})
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def plot_learning_curve(eval_csv: Path, png: Path) -> None:
    """Success rate (periodic fixed-seed evaluation, NFE 100) against training wall-clock minutes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not eval_csv.is_file():
        return
    with open(eval_csv) as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    minutes = [float(r["minutes"]) for r in rows]
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for vis, color in (("visible", "tab:blue"), ("invisible", "tab:orange")):
        ax.plot(minutes, [float(r[f"success_{vis}"]) for r in rows], "-o", ms=3, color=color,
                label=f"success, robot {vis}")
        ax.plot(minutes, [float(r[f"collision_{vis}"]) for r in rows], ":", color=color, alpha=0.7,
                label=f"collision, robot {vis}")
    ax.axvspan(0.0, minutes[0], color="0.85", alpha=0.6, lw=0)
    ax.text(minutes[0] / 2, 0.5, "ORCA demos,\nBC, critic", ha="center", va="center", fontsize=7, rotation=90)
    ax.set_xlim(0.0, max(minutes) * 1.02)
    ax.set_xlabel("training wall-clock, minutes (one CPU core)")
    ax.set_ylabel("rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center right")
    ax.set_title("QSM teacher learning curve (fixed evaluation seeds, NFE 100 DDPM)", fontsize=9)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120)
    plt.close(fig)


def ship(trainer: Trainer, args: Args) -> None:
    """Write the selected teacher with its 500-seed evaluation to args.ship (e.g. policies/checkpoints/teacher_qsm).

    The selected weights are those of the best periodic evaluation (seeds from args.eval_seed, not
    the test seeds), or the final weights when no evaluation ran.
    """
    from policies.teacher.policy import actor_from_tensors

    selection = {"weights": "final"}
    best = trainer.out / "teacher_best"
    if (best.with_name(best.name + ".json")).is_file():
        tensors, meta = load_checkpoint(best)
        trainer.shipped_actor.load_state_dict(actor_from_tensors(tensors, trainer.config).state_dict())
        selection = {"weights": "best periodic evaluation", "periodic_eval": meta.get("periodic_eval"),
                     "rule": "max mean success (visible, invisible) - 1e-3 * mean time to goal, "
                             f"{args.eval_episodes} episodes per visibility from seed {args.eval_seed}"}
    t0 = time.monotonic()
    evaluation = final_evaluation(trainer.shipped_actor, args)
    trainer.save_teacher(Path(args.ship), extra={
        "selection": selection, "evaluation": evaluation,
        "evaluation_wall_clock_minutes": round((time.monotonic() - t0) / 60.0, 2)})
    tqdm_write(json.dumps(evaluation, indent=2))


def load_run_teacher(stem: str | Path) -> Actor:
    """The actor of a teacher checkpoint written by this script (for scripts and tests)."""
    from policies.teacher.policy import actor_from_tensors

    tensors, meta = load_checkpoint(stem)
    return actor_from_tensors(tensors, TeacherConfig.from_dict(meta["teacher_config"]))


if __name__ == "__main__":
    main(sys.argv[1:])
