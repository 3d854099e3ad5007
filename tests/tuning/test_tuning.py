"""Gain tuning: deterministic scores that rank gains sensibly, a resumable seeded study, the CLI's files and errors."""

import json

import pytest
from typer.testing import CliRunner

from twin.rover.controller import GAINS_FILE, WheelGains, load_gains
from twin.rover.tuning import CRITERIA, GainRig, TuningConfig, tune, with_design

optuna = pytest.importorskip("optuna")

#: Short drives on the capsule wheels: the same code paths as the defaults, a fraction of the time.
SHORT = TuningConfig(wheels="fast", step_hold_s=0.4, figure_eight_s=2.0, episode_s=2.0, episode_humans=1,
                     max_overshoot=1.0)
SLUGGISH = WheelGains(kp_nm_s_per_rad=0.1, ki_nm_per_rad=1.0, kff_nm_s_per_rad=0.0)


@pytest.fixture(scope="module")
def rig():
    return GainRig(SHORT)


def test_scores_are_deterministic_and_rank_sluggish_gains_worse(rig):
    shipped = load_gains(GAINS_FILE)
    a, _ = rig.score(shipped)
    b, _ = rig.score(shipped)
    assert a.criteria() == b.criteria()
    bad, _ = rig.score(SLUGGISH)
    # A tenth of the proportional gain and almost no integral: slow, overshooting (windup-free but
    # under-damped) steps and worse tracking.
    assert bad.objective > a.objective
    assert bad.settling_time_s >= a.settling_time_s
    assert bad.tracking_error > a.tracking_error
    for value in a.criteria().values():
        assert 0.0 <= value < 10.0


def test_saturation_counts_motor_limit_steps(rig):
    # Huge gains amplify the encoder's quantisation into torque chatter at the limit.
    hot, _ = rig.score(WheelGains(kp_nm_s_per_rad=5.0, ki_nm_per_rad=300.0))
    calm, _ = rig.score(load_gains(GAINS_FILE))
    assert hot.saturation_fraction > calm.saturation_fraction + 0.05


def test_study_is_resumable_and_selection_never_regresses(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    # The start is its own reference: whatever the search finds may not be worse on any criterion.
    first = tune(SHORT, SLUGGISH, reference=SLUGGISH, trials=4, storage=url, progress=False)
    assert first.trials == 4 and first.trials_run_now == 4
    again = tune(SHORT, SLUGGISH, reference=SLUGGISH, trials=7, storage=url, progress=False)
    assert again.trials == 7 and again.trials_run_now == 3
    study = optuna.load_study(study_name="wheel_gains", storage=url)
    assert study.trials[0].params == {"kp": 0.1, "ki": 1.0, "kff": 0.0}  # trial 0: the starting gains
    assert len({tuple(sorted(t.params.items())) for t in study.trials}) == 7  # a resume does not replay proposals
    for c in CRITERIA:
        assert getattr(again.score, c) <= getattr(again.start_score, c)
    assert again.feasible and again.score.objective <= again.start_score.objective
    with pytest.raises(ValueError, match="another tuning configuration"):
        tune(TuningConfig(wheels="fast", seed=1), SLUGGISH, reference=SLUGGISH, trials=8, storage=url, progress=False)
    with pytest.raises(ValueError, match="other reference gains"):
        tune(SHORT, SLUGGISH, reference=None, trials=8, storage=url, progress=False)


def test_reference_constraints_mark_worse_trials_infeasible(tmp_path):
    shipped = load_gains(GAINS_FILE)
    res = tune(SHORT, SLUGGISH, reference=shipped, trials=3, storage=f"sqlite:///{tmp_path / 's.db'}",
               progress=False)
    start = next(h for h in res.history if h["trial"] == 0)
    assert not start["feasible"]  # the sluggish start is worse than the shipped gains somewhere
    if res.feasible:
        for c in CRITERIA:
            assert getattr(res.score, c) <= getattr(res.reference_score, c)


@pytest.mark.parametrize("penalty", [0.0, 100.0])
def test_the_sampler_sees_the_objective_plus_the_penalised_reference_violations(tmp_path, penalty):
    from dataclasses import replace

    from twin.rover.tuning import objective_value

    config = replace(SHORT, reference_penalty=penalty)
    url = f"sqlite:///{tmp_path / 's.db'}"
    tune(config, SLUGGISH, reference=load_gains(GAINS_FILE), trials=3, storage=url, progress=False)
    for t in optuna.load_study(study_name="wheel_gains", storage=url).trials:
        c = t.user_attrs["criteria"]
        objective = objective_value(config, c["tracking_error"], c["overshoot"], c["settling_time_s"],
                                    c["saturation_fraction"])
        violation = sum(max(0.0, v) for k, v in t.user_attrs["constraints"].items() if k.endswith("_vs_reference"))
        assert t.value == pytest.approx(objective + penalty * violation)
    with pytest.raises(ValueError, match="reference_penalty"):
        TuningConfig(reference_penalty=-1.0)


def test_same_seed_same_study(tmp_path):
    runs = [tune(SHORT, SLUGGISH, trials=3, storage=f"sqlite:///{tmp_path / f'{i}.db'}", progress=False)
            for i in range(2)]
    assert runs[0].history == runs[1].history


def test_design_overrides():
    assert with_design(SHORT.design, {"chassis_mass_kg": 20}).chassis_mass_kg == 20.0
    with pytest.raises(ValueError, match="unknown rover design field"):
        with_design(SHORT.design, {"chassis_mas_kg": 20})


def test_cli_writes_gains_report_plot_and_refuses_bad_input(tmp_path):
    from twin.cli import app

    runner = CliRunner()
    out = tmp_path / "gains.json"
    res = runner.invoke(app, ["tune-gains", "--out", str(out), "--trials", "2", "--wheels", "fast", "--humans", "0",
                              "--start-gains", "0.1,1.0,0", "--no-progress", "--holdout-seeds", "1"])
    assert res.exit_code == 0, res.output
    gains = load_gains(out)
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert report["trials"] == 2 and report["start"]["gains"]["kp_nm_s_per_rad"] == 0.1
    assert report["tuned"]["gains"]["kp_nm_s_per_rad"] == gains.kp_nm_s_per_rad
    assert "reference" in report and out.with_suffix(".png").stat().st_size > 10_000
    assert set(report["holdout_seeds"]["1"]) >= {"tuned", "start", "reference"}
    assert json.loads(out.read_text())["provenance"]["source"] == "twin tune-gains"
    for args in (["--out", str(GAINS_FILE)], ["--out", "/proc/no/such.json"],
                 ["--out", str(out), "--design", "nope=1"], ["--out", str(out), "--start-gains", "9,1,0"]):
        res = runner.invoke(app, ["tune-gains", *args, "--trials", "1"])
        assert res.exit_code == 2, (args, res.output)
