"""Run folders: refusal to overwrite, append-as-you-go journal, torn-line recovery, config-checked resume."""

import json
import math

import pytest

from twin.eval.run_folder import RunFolderError, atomic_write_text, config_differences, open_run_folder
from twin.provenance import code_state, git_dirty, git_modified_files

CONFIG = {"policy": "orca", "seed": 3, "world": {"humans": 5, "radius_m": 4.0}}


def _recs(ids):
    return [{"episode_id": i, "success": i % 2 == 0, "time_s": float("nan") if i % 3 else i * 0.25} for i in ids]


def test_fresh_folder_appends_then_finishes_with_the_summary_last(tmp_path):
    out = tmp_path / "run"
    with open_run_folder(out, CONFIG) as f:
        assert json.loads((out / "config.json").read_text()) == CONFIG
        f.append(_recs([2, 0]))
        assert len((out / "episodes.jsonl").read_text().splitlines()) == 2  # on disk before finish
        assert not (out / "summary.json").exists()
        f.append(_recs([1]))
        with pytest.raises(RunFolderError, match="already"):
            f.append(_recs([1]))
        path = f.finish({"episodes": 3}, provenance={"wall_s": 1.0})
    summary = json.loads(path.read_text())
    assert summary == {"episodes": 3, "config": CONFIG}
    rows = (out / "episodes.csv").read_text().splitlines()
    assert rows[0] == "episode_id,success,time_s" and [r.split(",")[0] for r in rows[1:]] == ["0", "1", "2"]
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "episodes.csv", "episodes.jsonl",
                                                      "provenance.json", "summary.json"]
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["wall_s"] == 1.0
    assert prov["code"] == code_state()  # commit, dirty flag and modified files of the code that ran


def test_code_state_names_the_modified_tracked_files(tmp_path):
    import subprocess

    repo = tmp_path / "repo"
    repo.mkdir()
    run = lambda *a: subprocess.run(["git", *a], cwd=repo, check=True, capture_output=True)  # noqa: E731
    run("init", "-q")
    (repo / "a.py").write_text("x = 1\n")
    run("add", "a.py")
    run("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "a")
    assert git_modified_files(repo) == [] and not git_dirty(repo)
    (repo / "a.py").write_text("x = 2\n")
    (repo / "untracked.py").write_text("")
    assert git_modified_files(repo) == ["a.py"] and git_dirty(repo)
    assert git_modified_files(tmp_path / "nowhere") is None


def test_a_folder_with_results_is_not_replaced_without_asking(tmp_path):
    out = tmp_path / "run"
    open_run_folder(out, CONFIG).finish({"episodes": 0})
    with pytest.raises(RunFolderError, match="--overwrite"):
        open_run_folder(out, CONFIG)
    with pytest.raises(RunFolderError, match="not both"):
        open_run_folder(out, CONFIG, overwrite=True, resume=True)
    (out / "notes.txt").write_text("mine")
    with open_run_folder(out, {**CONFIG, "seed": 4}, overwrite=True) as f:
        assert f.records == [] and not (out / "summary.json").exists()
    assert (out / "notes.txt").read_text() == "mine"  # only the run's own files are removed
    assert json.loads((out / "config.json").read_text())["seed"] == 4


def test_paths_that_cannot_hold_a_folder_are_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="not a folder"):
        open_run_folder(tmp_path / "file", CONFIG)
    with pytest.raises(RunFolderError, match="is a file"):
        open_run_folder(tmp_path / "file" / "run", CONFIG)
    with pytest.raises(RunFolderError, match="not writable"):
        open_run_folder("/proc/crowdtwin_run", CONFIG)


def test_resume_keeps_finished_records_drops_a_torn_line_and_checks_the_config(tmp_path):
    out = tmp_path / "run"
    f = open_run_folder(out, CONFIG)
    f.append(_recs([0, 1, 2]))
    f.close()
    journal = out / "episodes.jsonl"
    journal.write_bytes(journal.read_bytes() + b'{"episode_id": 3, "succ')  # killed mid-write
    with pytest.raises(RunFolderError, match=r"seed: folder has 3, now 4"):
        open_run_folder(out, {**CONFIG, "seed": 4}, resume=True)
    with pytest.raises(RunFolderError, match=r"world.radius_m"):
        open_run_folder(out, {**CONFIG, "world": {"humans": 5, "radius_m": 5.0}}, resume=True)
    with open_run_folder(out, CONFIG, resume=True) as g:
        assert g.done == {0, 1, 2}
        assert math.isnan(g.records[1]["time_s"]) and g.records[0]["time_s"] == 0.0
        assert journal.read_bytes().endswith(b"}\n")  # the torn line is gone from the file too
        g.append(_recs([3]))
    lines = journal.read_text().splitlines()
    assert [json.loads(s)["episode_id"] for s in lines] == [0, 1, 2, 3]


def test_damage_before_the_last_line_is_an_error_not_silently_dropped(tmp_path):
    out = tmp_path / "run"
    with open_run_folder(out, CONFIG) as f:
        f.append(_recs([0, 1]))
    journal = out / "episodes.jsonl"
    lines = journal.read_text().splitlines(keepends=True)
    journal.write_text("garbage\n" + "".join(lines))
    with pytest.raises(RunFolderError, match="line 1 is damaged"):
        open_run_folder(out, CONFIG, resume=True)
    journal.write_text(lines[0] + lines[0])
    with pytest.raises(RunFolderError, match="twice"):
        open_run_folder(out, CONFIG, resume=True)


def test_resume_of_a_missing_folder_starts_fresh_and_a_folder_in_use_is_refused(tmp_path):
    out = tmp_path / "new"
    with open_run_folder(out, CONFIG, resume=True) as f:
        assert f.records == []
        with pytest.raises(RunFolderError, match="in use"):
            open_run_folder(out, CONFIG, resume=True)
    open_run_folder(out, CONFIG, resume=True).close()  # lock released on close


def test_config_differences_and_atomic_write(tmp_path):
    assert config_differences({"a": 1, "b": {"c": float("nan")}}, {"a": 1, "b": {"c": float("nan")}}) == []
    assert config_differences({"a": [1, 2]}, {"a": [1, 3], "z": 0}) == [
        "a: folder has [1, 2], now [1, 3]", "z (not in the folder's config)"]
    target = tmp_path / "x.json"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two" and [p.name for p in tmp_path.iterdir()] == ["x.json"]
