"""Distil every student from a teacher checkpoint in one resumable command (paper section IV.B, Algorithm 1).

    python scripts/distill.py --teacher policies/checkpoints/teacher_qsm            # full run (~45 min), ships students
    python scripts/distill.py --teacher policies/checkpoints/teacher_qsm --quick    # minutes, ships nothing

Stages (each skipped when its output exists in ``--run-dir``, so a killed run resumes; a stage
interrupted mid-way resumes from its last saved state):

1. ``data``: teacher rollouts over the scenario mix (``policies.students.data``), the teacher's
   actions there and its probability-flow ODE paths from standard noise;
2. ``prior_full`` and ``prior_diag``: the state-conditioned Gaussian prior with a full (Cholesky)
   and a diagonal covariance; the lower held-out NLL is kept (= ``bc_gaussian``, and
   ``student_flow``'s prior);
3. ``paired``: a prior sample x_T for every state and the teacher's reverse process started there;
4. ``student_flow``, ``rectified_flow``, ``consistency``: the heads (``policies.students.train``);
5. ``flow_unpaired`` (``--ablations``): the student flow trained on independent (prior sample,
   teacher action) pairs.

Each shipped student is ``<ship-dir>/<name>.safetensors`` + ``.json`` (config, exact command, commit,
wall-clock, learning curve, validation evaluation, and the SHA-256 of the teacher it came from).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from policies.checkpoint import CheckpointError, load_checkpoint  # noqa: E402

STUDENTS = ("bc_gaussian", "student_flow", "rectified_flow", "consistency")
#: Validation episodes for the learning curves: fixed seeds disjoint from training (1000+) and evaluation (0).
VALIDATION_SCENES = (("circle", 15, "visible"), ("square", 20, "invisible"))


def git_commit() -> str:
    """The commit the students are trained from, marked "+dirty" when tracked files differ from it."""
    from twin.provenance import git_commit as commit
    from twin.provenance import git_dirty

    return commit() + ("+dirty" if git_dirty() else "")


def progress_bar():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), transient=False)


def validation_eval(policy, episodes: int) -> dict:
    """Success and return on fixed validation seeds (half the episodes in each VALIDATION_SCENES entry)."""
    from policies.students.data import VALIDATION_SEED
    from twin.crowd.kinematic import WorldConfig
    from twin.crowd.scenarios import ScenarioConfig
    from twin.eval.runner import evaluate

    out: dict = {}
    success, ret = [], []
    for kind, n, vis in VALIDATION_SCENES:
        cfg = WorldConfig(scenario=ScenarioConfig(kind=kind, num_humans=n), visibility=vis)
        s = evaluate(policy, cfg, episodes=episodes // 2, seed=VALIDATION_SEED, progress=False).summary
        out[f"val_success_{kind}{n}_{vis}"] = s["success_rate"]["mean"]
        success.append(s["success_rate"]["mean"])
        ret.append(s["mean_return"]["mean"])
    out["val_success"] = float(np.mean(success))
    out["val_return"] = float(np.mean(ret))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--teacher", type=Path, default=ROOT / "policies" / "checkpoints" / "teacher_qsm")
    p.add_argument("--run-dir", type=Path, default=None, help="default runs/distill/<teacher sha[:12]>[_quick]")
    p.add_argument("--ship-dir", type=Path, default=None, help="default policies/checkpoints (none with --quick)")
    p.add_argument("--quick", action="store_true", help="tiny data set and few iterations (minutes); ships nothing "
                   "unless --ship-dir is given")
    p.add_argument("--episodes-per-group", type=int, default=128)
    p.add_argument("--iterations", type=int, default=None, help="per flow/consistency head (default 10000, "
                   "the learning curves' choice; --quick 300)")
    p.add_argument("--prior-iterations", type=int, default=None, help="the Gaussian priors (default 20000; "
                   "--quick: --iterations)")
    p.add_argument("--batch-size", type=int, default=512)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--eval-episodes", type=int, default=100, help="validation episodes per learning-curve point")
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--only", nargs="+", choices=["data", "prior_full", "prior_diag", "paired", *STUDENTS[1:],
                                                 "flow_unpaired", "flow_paired_ode"], default=None)
    p.add_argument("--ablations", action="store_true", help="also train the unpaired flow ablation")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.episodes_per_group < 1 or args.batch_size < 1 or args.eval_episodes < 2:
        p.error("--episodes-per-group and --batch-size must be >= 1, --eval-episodes >= 2")
    for name in ("iterations", "prior_iterations", "eval_every"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    try:
        _, teacher_meta = load_checkpoint(args.teacher)
    except CheckpointError as err:
        p.error(f"--teacher: {err}")
    torch.set_num_threads(args.threads)
    return run(args, teacher_meta)


def run(args, teacher_meta: dict) -> int:
    from policies.students.data import DEFAULT_GROUPS, ODE_GRID, DataConfig, collect_states, label_ode, label_paired
    from policies.students.heads import HeadConfig
    from policies.students.model import Student, StudentConfig
    from policies.students.policy import StudentPolicy, save_student
    from policies.students.train import ConsistencyLoss, FitConfig, fit, flow_loss, prior_loss
    from policies.teacher.model import TeacherConfig
    from policies.teacher.policy import load_teacher

    sha = teacher_meta["weights_sha256"]
    run_dir = args.run_dir or ROOT / "runs" / "distill" / (sha[:12] + ("_quick" if args.quick else ""))
    run_dir.mkdir(parents=True, exist_ok=True)
    ship_dir = args.ship_dir if args.ship_dir is not None else \
        (None if args.quick else ROOT / "policies" / "checkpoints")
    iterations = args.iterations or (300 if args.quick else 10_000)
    prior_iterations = args.prior_iterations or (iterations if args.quick else 20_000)
    eval_every = args.eval_every or max(iterations // 4, 1)
    eval_episodes = 10 if args.quick and args.eval_episodes == 100 else args.eval_episodes
    command = "python " + " ".join(["scripts/distill.py", *sys.argv[1:]])
    wants = lambda stage: args.only is None or stage in args.only  # noqa: E731
    teacher = load_teacher(checkpoint=args.teacher)
    tconf = TeacherConfig.from_dict(teacher_meta["teacher_config"])
    (run_dir / "run.json").write_text(json.dumps({"command": command, "teacher": str(args.teacher),
                                                  "teacher_sha256": sha, "commit": git_commit()}, indent=2) + "\n")

    # ------------------------------------------------------------------------------- 1. data
    data_cfg = DataConfig(episodes_per_group=4, holdout_every=4) if args.quick else \
        DataConfig(episodes_per_group=args.episodes_per_group)
    data_path = run_dir / "data.npz"
    if not data_path.is_file():
        t0 = time.perf_counter()
        with progress_bar() as prog:
            task = prog.add_task("teacher rollouts (scenario groups)", total=len(DEFAULT_GROUPS))
            data = collect_states(teacher, DEFAULT_GROUPS, data_cfg, progress=lambda g: prog.advance(task))
        start, path = label_ode(teacher, data["embedding"], seed=data_cfg.seed)
        data.update(ode_start=start, ode_path=path)
        _save_npz(data_path, data, {"teacher_sha256": sha, "config": vars(data_cfg), "groups": DEFAULT_GROUPS,
                                    "ode_grid": ODE_GRID, "wall_s": round(time.perf_counter() - t0, 1)})
        print(f"data: {data['embedding'].shape[0]} states in {time.perf_counter() - t0:.0f} s -> {data_path}")
    data, data_meta = _load_npz(data_path, sha)
    val_mask = data["validation"]
    print(f"data: {val_mask.size} states ({int(val_mask.sum())} held out)")

    def split(keys):
        t = {k: torch.from_numpy(data[k][~val_mask]) for k in keys}
        v = {k: torch.from_numpy(data[k][val_mask]) for k in keys}
        return t, v

    def new_model(kind: str, covariance: str = "full") -> Student:
        cfg = StudentConfig(kind=kind, encoder=tconf.actor_encoder, schedule=tconf.schedule,
                            head=HeadConfig(embed_dim=tconf.actor_encoder.embed_dim, hidden=tuple(args.hidden),
                                            covariance=covariance),
                            steps=0 if kind == "bc_gaussian" else 3, action_space=teacher.action_space)
        m = Student(cfg)
        # The teacher's encoder, frozen: the student's heads see exactly the embeddings of the data set.
        m.encoder.load_state_dict(teacher.actor.encoder.state_dict())
        m.encoder.requires_grad_(False)
        return m

    def evaluator(model: Student, kind: str):
        def on_eval(it: int) -> dict:
            model.refresh()
            return validation_eval(StudentPolicy(_clone(model), name=kind), eval_episodes)
        return on_eval

    def train_head(stage: str, model: Student, module, loss_fn, keys, iters: int,
                   after_step=None) -> tuple[list, float]:
        train, val = split(keys)
        cfg = FitConfig(iterations=iters, batch_size=args.batch_size, log_every=max(iters // 40, 1),
                        eval_every=eval_every, save_every=max(iters // 10, 1))
        t0 = time.perf_counter()
        with progress_bar() as prog:
            task = prog.add_task(stage, total=iters)
            rows = fit(model, module, loss_fn, train, val, cfg, run_dir=run_dir / stage,
                       on_eval=evaluator(model, model.config.kind), after_step=after_step,
                       progress=lambda it: prog.update(task, completed=it), command=command)
        return rows, time.perf_counter() - t0

    def finish(stage: str, model: Student, rows: list, wall: float, extra: dict) -> None:
        meta = {"stage": stage, "iterations": rows[-1]["iteration"], "wall_clock_s": round(rows[-1]["wall_s"], 1),
                "learning_curve": rows, "final_val_loss": rows[-1]["val_loss"], **extra}
        save_student(run_dir / stage / "final", model, _provenance(meta, command, sha, args.teacher, run_dir / stage,
                                                                  data_meta))

    def done(stage: str) -> bool:
        return (run_dir / stage / "final.json").is_file()

    def load_final(stage: str) -> Student:
        from policies.students.policy import load_student_model
        m, _ = load_student_model(run_dir / stage / "final", teacher=args.teacher)
        return m

    # ------------------------------------------------------------------------------- 2. priors
    for cov in ("full", "diag"):
        stage = f"prior_{cov}"
        if wants(stage) and not done(stage):
            m = new_model("bc_gaussian", cov)
            rows, wall = train_head(stage, m, m.prior, prior_loss, ("embedding", "action"), prior_iterations)
            finish(stage, m, rows, wall, {"covariance": cov})
    nll = {cov: json.loads((run_dir / f"prior_{cov}" / "final.json").read_text())["final_val_loss"]
           for cov in ("full", "diag") if done(f"prior_{cov}")}
    if not nll:
        return 0
    best = min(nll, key=nll.get)
    print(f"prior held-out NLL (nats): {nll}; using {best}")
    prior_model = load_final(f"prior_{best}")
    choice = {"prior_covariance": best, "prior_val_nll": nll}
    if wants("prior_full") or wants("prior_diag"):  # an --only run of other stages leaves the shipped prior alone
        ship(ship_dir, "bc_gaussian", run_dir / f"prior_{best}" / "final", choice)

    # ------------------------------------------------------------------------------- 3. paired labels
    paired_path = run_dir / "paired.npz"
    if not paired_path.is_file() and (wants("paired") or wants("student_flow") or wants("flow_unpaired")):
        t0 = time.perf_counter()
        rng = np.random.default_rng([data_cfg.seed, 17])
        eps = rng.standard_normal((val_mask.size, 2)).astype(np.float32)
        with torch.no_grad():
            x_t = torch.cat([prior_model.prior.sample(torch.from_numpy(data["embedding"][lo:lo + 8192]),
                                                      torch.from_numpy(eps[lo:lo + 8192]))
                             for lo in range(0, val_mask.size, 8192)]).numpy()
        paired = {"paired_start": x_t,
                  "paired_action": label_paired(teacher, data["embedding"], x_t, seed=data_cfg.seed),
                  "paired_ode_action": label_paired(teacher, data["embedding"], x_t, seed=data_cfg.seed,
                                                    sampler="ddim")}
        _save_npz(paired_path, paired,
                  {"teacher_sha256": sha, "prior": best, "wall_s": round(time.perf_counter() - t0, 1)})
    if paired_path.is_file():
        data.update(_load_npz(paired_path, sha)[0])

    # ------------------------------------------------------------------------------- 4. heads
    def flow_stage(stage: str, kind: str, start_key: str, end_key: str, extra: dict) -> None:
        if not wants(stage) or done(stage):
            return
        m = new_model(kind, best if kind == "student_flow" else "full")  # the prior's covariance kind
        if kind == "student_flow":
            m.prior.load_state_dict(prior_model.prior.state_dict())
            m.prior.requires_grad_(False)
        rows, wall = train_head(stage, m, m.field, flow_loss(start_key, end_key), ("embedding", start_key, end_key),
                                iterations)
        finish(stage, m, rows, wall, extra)

    flow_stage("student_flow", "student_flow", "paired_start", "paired_action",
               {**choice, "pairs": "prior sample x_T -> teacher DDPM started at x_T (Algorithm 1)"})
    if args.ablations or (args.only and {"flow_unpaired", "flow_paired_ode"} & set(args.only)):
        data["unpaired_start"] = data["paired_start"]
        flow_stage("flow_unpaired", "student_flow", "unpaired_start", "action",
                   {**choice, "pairs": "prior sample x_T -> the teacher's own action (independent noise)"})
        flow_stage("flow_paired_ode", "student_flow", "paired_start", "paired_ode_action",
                   {**choice, "pairs": "prior sample x_T -> teacher DDIM ODE (100 steps) started at x_T"})
    data["ode_end"] = data["ode_path"][:, -1].copy()
    flow_stage("rectified_flow", "rectified_flow", "ode_start", "ode_end",
               {"pairs": "standard normal x_{T-1} -> teacher DDIM ODE sample from it (100 steps)"})
    if wants("consistency") and not done("consistency"):
        m = new_model("consistency")
        loss = ConsistencyLoss(m, ODE_GRID)
        rows, wall = train_head("consistency", m, m.field, loss, ("embedding", "ode_path"), iterations,
                                after_step=lambda model: loss.after_step(model))
        finish("consistency", m, rows, wall, {"grid": list(ODE_GRID), "target_ema": loss.ema,
                                              "chain_levels": list(m.config.chain_levels)})
    for stage in ("student_flow", "rectified_flow", "consistency"):
        if done(stage):
            ship(ship_dir, stage, run_dir / stage / "final", choice if stage == "student_flow" else {})
    return 0


def _clone(model):
    import copy
    c = copy.deepcopy(model)
    c.refresh()
    return c


def _provenance(meta: dict, command: str, sha: str, teacher_path: Path, stage_dir: Path, data_meta: dict) -> dict:
    return {**meta, "command": command, "git_commit": git_commit(),
            "teacher": {"checkpoint": os.path.relpath(Path(teacher_path).resolve(), stage_dir.resolve()),
                        "weights_sha256": sha},
            "data": data_meta, "torch_threads": torch.get_num_threads()}


def ship(ship_dir: Path | None, name: str, final: Path, extra: dict) -> None:
    """Copy a stage's final checkpoint to ``<ship_dir>/<name>`` with the teacher path relative to it."""
    if ship_dir is None:
        return
    from policies.students.policy import load_student_model, save_student

    model, meta = load_student_model(final)
    teacher_abs = (final.parent / meta["teacher"]["checkpoint"]).resolve()
    meta = {k: v for k, v in meta.items() if k not in ("format_version", "weights_file", "weights_sha256",
                                                        "weights_bytes", "policy", "student_config")}
    meta["teacher"] = {**meta["teacher"], "checkpoint": os.path.relpath(teacher_abs, Path(ship_dir).resolve())}
    meta.update(extra)
    meta["shipped_as"] = name
    from policies.students.policy import StudentPolicy, reference_inputs

    policy = StudentPolicy(model, name=name)
    state, noise = reference_inputs(policy)
    meta["reference"] = {"inputs": "policies.students.policy.reference_inputs (seed 0)",
                         "actions_mps": policy.act(state, noise=noise).tolist()}
    save_student(Path(ship_dir) / name, model, meta)
    print(f"shipped {name} -> {Path(ship_dir) / name}")


def _save_npz(path: Path, arrays: dict, meta: dict) -> None:
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    path.with_suffix(".json").write_text(json.dumps(meta, indent=2, default=list) + "\n")


def _load_npz(path: Path, sha: str) -> tuple[dict, dict]:
    meta = json.loads(path.with_suffix(".json").read_text())
    if meta["teacher_sha256"] != sha:
        raise SystemExit(f"{path} was made from teacher {meta['teacher_sha256'][:12]}, not {sha[:12]}: "
                         "use another --run-dir")
    with np.load(path) as f:
        return {k: f[k] for k in f.files}, meta


if __name__ == "__main__":
    raise SystemExit(main())
