"""The QSM diffusion teacher's training run (``scripts/train_teacher.py``), read top to bottom.

Phases (``main``), each resumable after a kill (``--out-dir`` is a ``policies.training.RunFolder``):

1. ORCA demonstrations: CrowdNav's ORCA robot drives ``demo_episodes`` episodes; n-step
   transitions fill the replay buffer.
2. Behaviour cloning: diffusion denoising loss on the demonstrations.
3. Critic pre-training: TD3 twin critic fitted on the demonstrations, next actions from the BC
   policy (10-step DDIM + clipped noise), fast target updates (tau 0.02).
4. Online QSM in batched worlds (one scenario, or ``--mix`` of crowds side by side): DDPM-100 actions
   plus Gaussian exploration noise (0.1, decaying to 0), n-step TD3 critic with LayerNorm Q heads,
   actor regressed onto eps - c * grad Qbar / RMS (the denoising/BC term kept), an EMA of the
   actor's weights evaluated on fixed validation seeds and shipped, checkpoints, until
   ``--max-minutes`` of wall-clock (or ``--online-updates``).

The run folder, metrics logs, periodic evaluation, best-of selection and shipping are
``policies.training``; this file holds the teacher's recipe only. The defaults are the shipped
teacher's recipe; it was trained with (the flags spelled out)::

    python scripts/train_teacher.py --max-minutes 55 --critic-layernorm --actor-ema 0.9995 \
        --explore-noise 0.1 --explore-noise-final 0.0 --out-dir runs/teacher_ln --ship runs/teacher_ln/shipped

A smoke run (seconds): ``python scripts/train_teacher.py --smoke --out-dir runs/teacher_smoke``.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from policies.action_space import from_velocity, project, to_velocity
from policies.checkpoint import load_checkpoint
from policies.nets import EncoderConfig, state_arrays, state_tensors
from policies.teacher.diffusion import Schedule
from policies.teacher.model import Actor, TeacherConfig, TwinCritic
from policies.teacher.policy import TeacherPolicy, actor_from_tensors, sample_actions
from policies.teacher.qsm import RunningRMS, bc_loss, critic_loss, next_actions, qsm_actor_loss, soft_update
from policies.teacher.replay import NStepAccumulator, ReplayBuffer
from policies.training import cli
from policies.training.evaluation import BestOf, Every, evaluate_cells, selection_score
from policies.training.run import ResumeError, RunFolder, command_line
from policies.training.shipping import ship
from policies.training.worlds import CrowdCell, WorldMix, parse_cells
from twin.constants import step_discount as crowd_step_discount

PHASES = ("demos", "bc", "critic", "online", "done")
SCRIPT = "scripts/train_teacher.py"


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
    eval_nfe: int = 100
    """DDPM steps of the periodic and final evaluations (the paper's NFE 100; --smoke: 5)"""

    online_updates: int = 0
    """stop the online phase after this many online updates (0: run until --max-minutes); a budget that
    does not depend on the machine's speed (tests, exact reruns)"""

    teacher: dict = field(default_factory=dict, metadata={"cli": False})
    """the teacher architecture (TeacherConfig.to_dict()), filled in from the defaults, --smoke or --init-actor"""

    def __post_init__(self) -> None:
        for name in ("visibility", "demo_visibility"):
            if getattr(self, name) not in ("visible", "invisible", "mixed"):
                raise ValueError(f"Args.{name} must be visible, invisible or mixed, got {getattr(self, name)!r}")
        from policies.action_space import check_action_space

        check_action_space(self.action_space)
        if not self.explore_noise >= 0.0:
            raise ValueError(f"Args.explore_noise must be >= 0, got {self.explore_noise}")
        for name in ("max_minutes", "eval_every_minutes", "checkpoint_every_minutes", "log_every_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"Args.{name} must be positive, got {getattr(self, name)}")
        for name in ("num_envs", "demo_envs", "buffer_size", "n_step", "batch_size", "collect_nfe", "eval_episodes",
                     "final_eval_episodes", "updates_per_step", "eval_nfe"):
            if getattr(self, name) < 1:
                raise ValueError(f"Args.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("demo_episodes", "bc_updates", "critic_updates", "online_updates", "actor_starts_updates",
                     "learning_starts_steps", "seed", "eval_seed", "final_eval_seed"):
            if getattr(self, name) < 0:
                raise ValueError(f"Args.{name} must be >= 0, got {getattr(self, name)}")
        if self.init_actor and not Path(self.init_actor + ".json").is_file():
            raise ValueError(f"Args.init_actor: no checkpoint {self.init_actor}.json")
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
            self.eval_nfe = min(self.eval_nfe, 5)
            self.eval_episodes = min(self.eval_episodes, 4)
            self.final_eval_episodes = min(self.final_eval_episodes, 4)
            if not self.online_updates:  # a budget by updates (tests) keeps the wall-clock budget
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

            warm = read_metadata(self.init_actor)["teacher_config"]
            self.teacher = {**warm, "critic_layernorm": self.critic_layernorm}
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



def parse_args(argv: list[str] | None = None) -> Args:
    """Args from the command line (typed; a bad value is one error line and exit status 2)."""
    return cli.parse(Args, argv, prog="train_teacher.py")


def step_discount(v_pref: np.ndarray) -> np.ndarray:
    """CrowdNav's per-step discount gamma^(dt * v_pref) of each scene."""
    return crowd_step_discount(v_pref_mps=np.asarray(v_pref, dtype=np.float64))


def make_world(args: Args, visibility: str, num_envs: int):
    """The training world: one KinematicWorld of the scenario, or the --mix of crowds side by side."""
    if args.mix:
        scale = num_envs / args.num_envs
        cells = tuple(dataclasses.replace(c, num_envs=max(1, round(c.num_envs * scale))) for c in parse_cells(args.mix))
        return WorldMix(cells, visibility=visibility, max_humans=args.most_humans())
    from twin.crowd.kinematic import KinematicWorld, WorldConfig
    from twin.crowd.scenarios import ScenarioConfig

    scenario = ScenarioConfig(kind=args.scenario, num_humans=args.num_humans)
    return KinematicWorld(WorldConfig(scenario=scenario, visibility=visibility, num_envs=num_envs, autoreset=True,
                                      max_humans=args.max_humans or None))


def fingerprint(args: Args, config: TeacherConfig) -> dict:
    """What a resumed run must share with its folder: the networks' shapes and the data's layout."""
    return {"teacher_config": config.to_dict(), "action_space": args.action_space, "max_humans": args.most_humans()}


def legacy_fingerprint(meta: dict) -> dict:
    """The fingerprint of a resume.json written before fingerprints were stored (from its args)."""
    a = meta.get("args", {})
    most = a.get("max_humans") or (max(c.num_humans for c in parse_cells(a["mix"])) if a.get("mix")
                                   else a.get("num_humans", 5))
    return {"teacher_config": a.get("teacher"), "action_space": a.get("action_space", "box_clip"), "max_humans": most}


# -------------------------------------------------------------------------------------------------
# The teacher's networks and updates
# -------------------------------------------------------------------------------------------------
class Learner:
    """Actor, twin critic (and its target), the actor's weight average, optimisers and the QSM updates."""

    def __init__(self, args: Args, config: TeacherConfig, generator: torch.Generator) -> None:
        self.args = args
        self.config = config
        self.schedule = Schedule(config.schedule)
        self.gen = generator  # noise of the losses (diffusion times, eps, target smoothing)
        self.actor = Actor(config)
        if args.init_actor:
            self.actor.load_state_dict(actor_from_tensors(load_checkpoint(args.init_actor)[0], config).state_dict())
        self.critic = TwinCritic(config)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.ema_actor = copy.deepcopy(self.actor).requires_grad_(False) if args.actor_ema > 0.0 else None
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=args.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=args.critic_lr)
        self.rms = RunningRMS(args.rms_decay)

    @property
    def shipped_actor(self) -> Actor:
        """The actor that is evaluated, selected and shipped: the weight average when actor_ema > 0."""
        return self.ema_actor if self.ema_actor is not None else self.actor

    def set_lr(self, factor: float) -> None:
        for opt, lr in ((self.actor_opt, self.args.actor_lr), (self.critic_opt, self.args.critic_lr)):
            for group in opt.param_groups:
                group["lr"] = lr * factor

    def _step(self, opt: torch.optim.Optimizer, module: torch.nn.Module, loss: torch.Tensor) -> None:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.parameters(), self.args.grad_clip)
        opt.step()

    def bc_update(self, b: dict) -> dict:
        loss = bc_loss(self.actor, self.schedule, b["s"], b["a"], self.gen)
        self._step(self.actor_opt, self.actor, loss)
        return {"bc_loss": loss.item()}

    def critic_update(self, b: dict, tau: float) -> dict:
        a = self.args
        next_a = next_actions(self.actor, self.schedule, b["next_s"], num_steps=a.target_ddim_steps,
                              noise_std=a.target_noise, noise_clip=a.target_noise_clip, generator=self.gen,
                              space=a.action_space)
        loss, q1 = critic_loss(self.critic, self.target_critic, b["s"], b["a"], b["ret"], b["discount"],
                               b["next_s"], next_a)
        self._step(self.critic_opt, self.critic, loss)
        soft_update(self.target_critic, self.critic, tau)
        return {"critic_loss": loss.item(), "q_mean": float(q1.mean())}

    def actor_update(self, b: dict) -> dict:
        loss, info = qsm_actor_loss(self.actor, self.critic, self.schedule, b["s"], b["a"], self.rms,
                                    q_coef=self.args.q_coef, bc_coef=self.args.bc_coef, generator=self.gen)
        self._step(self.actor_opt, self.actor, loss)
        if self.ema_actor is not None:
            soft_update(self.ema_actor, self.actor, 1.0 - self.args.actor_ema)
        return {"actor_loss": info.loss, "grad_rms": info.grad_rms, "target_shift": info.target_shift}

    def end_pretraining(self) -> None:
        """Critic pre-training done: the target starts from the critic, the weight average from the BC actor."""
        self.target_critic.load_state_dict(self.critic.state_dict())
        if self.ema_actor is not None:
            self.ema_actor.load_state_dict(self.actor.state_dict())

    def state(self) -> dict:
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "target_critic": self.target_critic.state_dict(), "actor_opt": self.actor_opt.state_dict(),
                "critic_opt": self.critic_opt.state_dict(), "torch_loss": self.gen.get_state(),
                **({"ema_actor": self.ema_actor.state_dict()} if self.ema_actor is not None else {})}

    def load(self, state: dict, rms: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        if self.ema_actor is not None:
            self.ema_actor.load_state_dict(state.get("ema_actor", state["actor"]))
        self.critic.load_state_dict(state["critic"])
        self.target_critic.load_state_dict(state["target_critic"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.gen.set_state(state["torch_loss"])
        self.rms.load_state_dict(rms)
        self.set_lr(1.0)  # learning rates come from this command line


# -------------------------------------------------------------------------------------------------
# The run: counters, data, logs, checkpoints
# -------------------------------------------------------------------------------------------------
@dataclass
class Counters:
    """Where the run is (saved with every checkpoint)."""

    phase: str = "demos"
    phase_updates: int = 0
    updates: int = 0
    env_steps: int = 0
    episodes: int = 0
    demo_transitions: int = 0


class TeacherRun:
    """Everything a teacher run carries between phases: learner, buffer, RNG streams, counters, logs."""

    def __init__(self, args: Args, config: TeacherConfig, run: RunFolder) -> None:
        self.args = args
        self.run = run
        self.out = run.path
        seeds = np.random.SeedSequence(args.seed).spawn(4)
        self.np_sample = np.random.default_rng(seeds[0])  # minibatch indices
        self.np_world = np.random.default_rng(seeds[1])  # world reset seeds
        torch_loss = torch.Generator().manual_seed(int(seeds[2].generate_state(1)[0]))
        self.torch_act = torch.Generator().manual_seed(int(seeds[3].generate_state(1)[0]))  # behaviour noise
        self.learner = Learner(args, config, torch_loss)
        self.buffer = ReplayBuffer(args.buffer_size, args.most_humans())
        self.c = Counters()
        self.metrics = run.log("metrics")
        self.evals = run.log("eval")
        self.best = BestOf()
        self.eval_every = Every(args.eval_every_minutes)
        self.ckpt_every = Every(args.checkpoint_every_minutes)
        self.recent: list[tuple[str, bool, bool, float]] = []  # (visibility, success, collision, time)
        self.loss_acc: dict[str, list[float]] = {}
        self.last_log = -float("inf")

    def minutes(self) -> float:
        return self.run.minutes()

    def out_of_time(self) -> bool:
        return self.minutes() >= self.args.max_minutes

    # checkpoints --------------------------------------------------------------------------------
    def save(self) -> None:
        meta = {**dataclasses.asdict(self.c), "last_eval_min": self.eval_every.last, "best_score": self.best.best,
                "rms": self.learner.rms.state_dict(), "np_sample": self.np_sample.bit_generator.state,
                "np_world": self.np_world.bit_generator.state, "args": dataclasses.asdict(self.args)}
        state = {**self.learner.state(), "torch_act": self.torch_act.get_state()}
        self.run.save(state, meta, files={"replay.npz": self.buffer.save} if len(self.buffer) else None)
        self.ckpt_every.mark(self.minutes())

    def load(self) -> bool:
        """Continue from the run folder's last save (False: nothing to resume)."""
        loaded = self.run.load(legacy_fingerprint=legacy_fingerprint)
        if loaded is None:
            return False
        state, meta = loaded
        self.learner.load(state, meta["rms"])
        self.torch_act.set_state(state["torch_act"])
        self.c = Counters(**{f.name: meta[f.name] for f in dataclasses.fields(Counters)})
        self.eval_every.mark(float(meta["last_eval_min"]))
        self.best = BestOf(meta["best_score"])
        self.np_sample.bit_generator.state = meta["np_sample"]
        self.np_world.bit_generator.state = meta["np_world"]
        replay = self.run.file("replay.npz", meta, legacy="replay.npz")
        if replay is not None:
            self.buffer.load(replay)
        self.ckpt_every.mark(self.minutes())
        return True

    def next_phase(self, phase: str) -> None:
        """Close the current phase: a metrics row, then a checkpoint that starts `phase`."""
        self.c.phase, self.c.phase_updates = phase, 0
        self.write_metrics(force=True)
        self.save()

    # data ---------------------------------------------------------------------------------------
    def env_step(self, world, acc: NStepAccumulator, obs, a_world: np.ndarray, a_norm: np.ndarray):
        """Step `world`, fold the step into n-step transitions and the buffer; (next obs, finished episodes)."""
        state = state_arrays(obs)
        next_obs, reward, terminated, truncated, info = world.step(a_world)
        a_stored = project(np.asarray(a_norm, dtype=np.float32), self.args.action_space)
        batch = acc.step(state, a_stored, reward, step_discount(obs.v_pref), terminated, truncated,
                         state_arrays(next_obs), state_arrays(info["final_obs"]))
        if batch is not None:
            self.buffer.add(batch)
        self.c.env_steps += len(reward)
        for rec in info.get("episodes", []):
            self.c.episodes += 1
            vis = "visible" if rec.robot_visible else "invisible"
            self.recent.append((vis, bool(rec.success), bool(rec.collision),
                                float(rec.time_to_goal_s) if rec.success else float("nan")))
        return next_obs, len(info.get("episodes", []))

    def batch(self, limit: int | None = None) -> dict:
        return self.buffer.sample(self.args.batch_size, self.np_sample, limit=limit).tensors()

    def counted_update(self, values: dict) -> None:
        self.c.updates += 1
        self.c.phase_updates += 1
        self.log(**values)

    # logging ------------------------------------------------------------------------------------
    def log(self, **values: float) -> None:
        for k, v in values.items():
            self.loss_acc.setdefault(k, []).append(float(v))

    def write_metrics(self, force: bool = False) -> dict | None:
        now = time.monotonic()
        if not force and now - self.last_log < self.args.log_every_s:
            return None
        self.last_log = now
        c = self.c
        row = {"minutes": round(self.minutes(), 3), "phase": c.phase, "updates": c.updates,
               "env_steps": c.env_steps, "episodes": c.episodes, "buffer": len(self.buffer)}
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
        self.metrics.append(row)
        return row

    def tick(self, pbar) -> None:
        """After every update or step: progress bar, metrics row when due, checkpoint when due."""
        if pbar is not None:
            pbar.n = min(round(self.minutes() * 60.0, 1), pbar.total)
            pbar.set_postfix_str(f"{self.c.phase} upd={self.c.updates} ep={self.c.episodes}", refresh=False)
            pbar.update(0)
        row = self.write_metrics()
        if row is not None and pbar is not None:
            keys = [k for k in ("train_success_visible", "train_success_invisible", "bc_loss", "critic_loss",
                                "q_mean", "actor_loss", "collect_ms", "update_ms") if row.get(k, "") != ""]
            pbar.write(f"[{row['minutes']:.1f} min {row['phase']}] " + " ".join(f"{k}={row[k]}" for k in keys))
        if self.ckpt_every.due(self.minutes()):
            self.save()

    # evaluation and shipping --------------------------------------------------------------------
    def teacher_metadata(self) -> dict:
        from policies.nets import FEATURE_SCALE, ROBOT_SCALE

        a = self.args
        return {
            "policy": "teacher_qsm",
            "teacher_config": self.learner.config.to_dict(),
            "normalisation": {
                "joint_feature_scale": list(FEATURE_SCALE), "robot_feature_scale": list(ROBOT_SCALE),
                "action_space": a.action_space,
                "action": ("goal-frame velocity divided by v_pref, projected onto the unit disk"
                           if a.action_space == "disk" else
                           "goal-frame velocity divided by v_pref, clipped to the box [-1, 1]^2"),
            },
            "training": {
                "wall_clock_minutes": round(self.minutes(), 2), **dataclasses.asdict(self.c),
                "demo_episodes": a.demo_episodes,
                "args": {k: v for k, v in dataclasses.asdict(a).items() if k != "teacher"},
                "torch": torch.__version__,
            },
        }

    def save_teacher(self, stem: Path, **extra) -> None:
        tensors = {f"actor.{k}": v for k, v in self.learner.shipped_actor.state_dict().items()}
        ship(stem, tensors, run=self.run, metadata={**self.teacher_metadata(), **extra})

    def periodic_eval(self) -> dict:
        """Fixed validation seeds (never the test seeds): a row of eval.csv, best-of selection, a checkpoint."""
        a = self.args
        t0 = time.monotonic()
        row: dict = {"minutes": round(self.minutes(), 3), "updates": self.c.updates, "episodes": self.c.episodes,
                     "env_steps": self.c.env_steps}
        row.update(evaluate_actor(self.learner.shipped_actor, a.cells(a.eval_cells), episodes=a.eval_episodes,
                                  seed=a.eval_seed, action_space=a.action_space, nfe=a.eval_nfe))
        row["eval_s"] = round(time.monotonic() - t0, 1)
        self.evals.append(row)
        if self.best.offer(selection_score(row)):
            self.save_teacher(self.out / "teacher_best", periodic_eval=row)
        self.save_teacher(self.out / "teacher_last", periodic_eval=row)
        self.eval_every.mark(self.minutes())
        self.save()
        tqdm_write(f"eval @ {row['minutes']:.1f} min: " + ", ".join(
            f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        return row


def evaluate_actor(actor: Actor, cells, *, episodes: int, seed: int, action_space: str, nfe: int = 100) -> dict:
    """`evaluate_cells` of the actor sampled with DDPM at `nfe` (its train/eval mode is restored)."""
    was_training = actor.training
    try:
        return evaluate_cells(TeacherPolicy(actor, nfe=nfe, sampler="ddpm", action_space=action_space), cells,
                              episodes=episodes, seed=seed)
    finally:
        actor.train(was_training)


def evaluate_teacher(actor: Actor, *, kind: str, num_humans: int, visibility: str, episodes: int, seed: int,
                     nfe: int = 100, sampler: str = "ddpm", progress: bool = False, action_space: str = "disk") -> dict:
    """The full summary (``twin.eval``) of one cell and visibility for the actor."""
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import evaluate

    was_training = actor.training
    cfg = WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=num_humans), visibility=visibility,
                      num_envs=min(episodes, 100), autoreset=True)
    try:
        policy = TeacherPolicy(actor, nfe=nfe, sampler=sampler, action_space=action_space)
        return evaluate(policy, cfg, episodes=episodes, seed=seed, progress=progress).summary
    finally:
        actor.train(was_training)


def orca_reference(args: Args, path: Path) -> None:
    """ORCA's success on the periodic evaluation's cells and seeds (once per run folder), for comparison."""
    from policies.base import make_policy
    from twin.provenance import write_csv

    if path.is_file():
        return
    rows = []
    row = evaluate_cells(make_policy("orca"), args.cells(args.eval_cells), episodes=args.eval_episodes,
                         seed=args.eval_seed)
    for cell in args.cells(args.eval_cells):
        for vis in ("visible", "invisible"):
            key = f"{cell.name}_{vis}" if len(args.cells(args.eval_cells)) > 1 else vis
            rows.append({"cell": cell.name, "visibility": vis, "episodes": args.eval_episodes, "seed": args.eval_seed,
                         "success": row[f"success_{key}"], "collision": row[f"collision_{key}"]})
    write_csv(path, rows)


def final_evaluation(actor: Actor, args: Args) -> dict:
    """The shipped numbers: each final evaluation cell (default: the training scenario), visible and
    invisible, DDPM with ``eval_nfe`` steps, from seed ``final_eval_seed`` (the test seeds)."""
    out = {}
    for cell in args.cells(args.final_eval_cells):
        for vis in ("visible", "invisible"):
            out[f"{cell.kind}_{cell.num_humans}_{vis}_nfe{args.eval_nfe}_ddpm"] = {
                "episodes": args.final_eval_episodes, "seed": args.final_eval_seed,
                **evaluate_teacher(actor, kind=cell.kind, num_humans=cell.num_humans, visibility=vis,
                                   episodes=args.final_eval_episodes, seed=args.final_eval_seed, progress=True,
                                   action_space=args.action_space, nfe=args.eval_nfe),
            }
    return out


def tqdm_write(msg: str) -> None:
    from tqdm import tqdm

    tqdm.write(msg)


# -------------------------------------------------------------------------------------------------
# The run, phase by phase
# -------------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> None:
    from tqdm import tqdm

    from policies.base import make_policy

    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    torch.set_num_threads(1)
    config = TeacherConfig.from_dict(args.teacher)
    run = RunFolder(args.out_dir, command=command_line(SCRIPT, argv), fingerprint=fingerprint(args, config))
    t = TeacherRun(args, config, run)
    try:
        if args.resume and t.load():
            tqdm_write(f"resumed {args.out_dir} in phase {t.c.phase} at {t.minutes():.1f} min")
    except ResumeError as err:
        print(f"train_teacher.py: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    run.start(step=t.c.updates)
    (t.out / "args.json").write_text(json.dumps(dataclasses.asdict(args), indent=2) + "\n")
    pbar = tqdm(total=round(args.max_minutes * 60.0, 1), unit="s", desc="teacher", mininterval=2.0)

    # 1. ORCA demonstrations fill the replay buffer (a killed phase restarts from its beginning).
    if t.c.phase == "demos":
        world = make_world(args, args.demo_visibility, args.demo_envs)
        orca = make_policy("orca")
        obs = world.reset(seed=int(t.np_world.integers(2**31)))
        acc = NStepAccumulator(obs.batch_size, args.n_step)
        finished = 0
        while finished < args.demo_episodes:
            a_world = np.asarray(orca.act(obs), dtype=np.float64)
            a_norm = from_velocity(a_world, obs.v_pref, obs.goal_heading, args.action_space)
            obs, n = t.env_step(world, acc, obs, a_world, a_norm)
            finished += n
        t.c.demo_transitions = len(t.buffer)
        t.next_phase("bc")

    # 2. Behaviour cloning: the denoising loss on the demonstrations.
    while t.c.phase == "bc" and not t.out_of_time():
        if t.c.phase_updates >= args.bc_updates:
            t.next_phase("critic")
            break
        t.counted_update(t.learner.bc_update(t.batch(limit=t.c.demo_transitions)))
        t.tick(pbar)

    # 3. Critic pre-training on the demonstrations, next actions from the BC actor.
    while t.c.phase == "critic" and not t.out_of_time():
        if t.c.phase_updates >= args.critic_updates:
            t.learner.end_pretraining()
            t.next_phase("online")
            break
        t.counted_update(t.learner.critic_update(t.batch(limit=t.c.demo_transitions), args.critic_pretrain_tau))
        t.tick(pbar)

    # 4. Online QSM: collect with the live actor plus exploration noise, update critic and actor.
    if t.c.phase == "online":
        orca_reference(args, t.out / "eval_orca.csv")
        t.periodic_eval()
        world = make_world(args, args.visibility, args.num_envs)
        obs = world.reset(seed=int(t.np_world.integers(2**31)))
        acc = NStepAccumulator(obs.batch_size, args.n_step)
        steps = 0
        start_min = t.minutes()

        def budget_progress() -> float:
            """Fraction of this invocation's online budget used (drives the lr and exploration schedules)."""
            done = (t.minutes() - start_min) / max(args.max_minutes - start_min, 1e-9)
            if args.online_updates:
                done = max(done, t.c.phase_updates / args.online_updates)
            return min(max(done, 0.0), 1.0)

        def online_done() -> bool:
            return t.out_of_time() or (args.online_updates > 0 and t.c.phase_updates >= args.online_updates)

        while not online_done():
            progress = budget_progress()
            if args.lr_final_frac != 1.0:
                t.learner.set_lr(1.0 - (1.0 - args.lr_final_frac) * progress)
            t0 = time.monotonic()
            noise = torch.randn((obs.batch_size, args.collect_nfe, 2), generator=t.torch_act)
            a_norm = sample_actions(t.learner.actor, t.learner.schedule, state_tensors(obs), noise,
                                    nfe=args.collect_nfe, sampler="ddpm", space=args.action_space).numpy()
            sigma = args.explore_noise if args.explore_noise_final < 0.0 else \
                args.explore_noise + (args.explore_noise_final - args.explore_noise) * progress
            if sigma > 0.0:
                jitter = torch.randn((obs.batch_size, 2), generator=t.torch_act).numpy() * sigma
                a_norm = project(a_norm + jitter.astype(np.float32), args.action_space)
            a_world = to_velocity(a_norm, obs.v_pref, obs.goal_heading, args.action_space)
            obs, _ = t.env_step(world, acc, obs, a_world, a_norm)
            steps += 1
            t1 = time.monotonic()
            if steps > args.learning_starts_steps:
                for _ in range(args.updates_per_step):
                    if online_done():
                        break
                    b = t.batch()
                    values = t.learner.critic_update(b, args.tau)
                    if t.c.phase_updates >= args.actor_starts_updates:
                        values.update(t.learner.actor_update(b))
                    t.counted_update(values)
            t2 = time.monotonic()
            t.log(collect_ms=1000 * (t1 - t0), update_ms=1000 * (t2 - t1) / max(args.updates_per_step, 1),
                  explore_std=sigma)
            t.tick(pbar)
            if t.eval_every.due(t.minutes()):
                t.periodic_eval()
        t.periodic_eval()
        t.c.phase = "done"
        t.write_metrics(force=True)
        t.save()
    pbar.close()
    t.save_teacher(t.out / "teacher_final")
    plot_learning_curve(t.out / "eval.csv", t.out / "learning_curve.png")
    if args.ship and t.c.phase == "done":
        ship_teacher(t, args)


def plot_learning_curve(eval_csv: Path, png: Path) -> None:
    """Success rate (periodic fixed-seed evaluation, NFE 100) against training wall-clock minutes.

    With several evaluation cells: one panel per visibility, a line per cell, and ORCA's success on
    the same seeds (``eval_orca.csv`` beside the CSV) as a dashed level.
    """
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
    cells = [k[len("success_"):-len("_visible")] for k in rows[0] if k.startswith("success_") and
             k.endswith("_visible") and k != "success_visible"]
    if cells:
        orca = {}
        orca_csv = eval_csv.with_name("eval_orca.csv")
        if orca_csv.is_file():
            with open(orca_csv) as f:
                orca = {(r["cell"], r["visibility"]): float(r["success"]) for r in csv.DictReader(f)}
        fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for ax, vis in zip(axes, ("visible", "invisible"), strict=True):
            for i, cell in enumerate(cells):
                color = colors[i % len(colors)]
                ax.plot(minutes, [float(r.get(f"success_{cell}_{vis}") or "nan") for r in rows], "-o", ms=3,
                        color=color, label=cell)
                if (cell, vis) in orca:
                    ax.axhline(orca[(cell, vis)], color=color, ls="--", lw=0.8, alpha=0.7)
            ax.set_title(f"robot {vis} (dashed: ORCA, same seeds)", fontsize=9)
            ax.set_xlabel("training wall-clock, minutes (one CPU core, shared)")
            ax.grid(alpha=0.3)
            ax.set_ylim(-0.02, 1.02)
        axes[0].set_ylabel("success rate (validation seeds, NFE 100)")
        axes[1].legend(fontsize=7, loc="lower right")
        fig.suptitle("QSM teacher learning curve over crowd cells", fontsize=10)
        fig.tight_layout()
        png.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(png, dpi=120)
        plt.close(fig)
        return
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


def ship_teacher(t: TeacherRun, args: Args) -> None:
    """Write the selected teacher with its final evaluation to args.ship (e.g. policies/checkpoints/teacher_qsm).

    The selected weights are those of the best periodic evaluation (seeds from args.eval_seed, not
    the test seeds), or the final weights when no evaluation ran.
    """
    selection = {"weights": "final"}
    best = t.out / "teacher_best"
    if best.with_name(best.name + ".json").is_file():
        tensors, meta = load_checkpoint(best)
        t.learner.shipped_actor.load_state_dict(actor_from_tensors(tensors, t.learner.config).state_dict())
        selection = {"weights": "best periodic evaluation", "periodic_eval": meta.get("periodic_eval"),
                     "rule": "max mean success (visible, invisible; mean over the cells) - 1e-3 * mean time to "
                             f"goal, {args.eval_episodes} episodes per cell and visibility from seed {args.eval_seed}"}
    t0 = time.monotonic()
    evaluation = final_evaluation(t.learner.shipped_actor, args)
    t.save_teacher(Path(args.ship), selection=selection, evaluation=evaluation,
                   evaluation_wall_clock_minutes=round((time.monotonic() - t0) / 60.0, 2))
    tqdm_write(json.dumps({k: v["success_rate"] for k, v in evaluation.items()}, indent=2))


def load_run_teacher(stem: str | Path) -> Actor:
    """The actor of a teacher checkpoint written by this run (for scripts and tests)."""
    tensors, meta = load_checkpoint(stem)
    return actor_from_tensors(tensors, TeacherConfig.from_dict(meta["teacher_config"]))
