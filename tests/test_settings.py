import os

import nbformat
import pytest

from dpgcore import rl, settings
from dpgcore.course import build


def test_workers_default_to_the_cpus_and_take_a_positive_integer(monkeypatch):
    monkeypatch.delenv(settings.WORKERS_VAR, raising=False)
    assert settings.workers() == len(os.sched_getaffinity(0))
    monkeypatch.setenv(settings.WORKERS_VAR, "3")
    assert settings.workers() == 3
    for bad in ("0", "-1", "two", "1.5", ""):
        monkeypatch.setenv(settings.WORKERS_VAR, bad)
        with pytest.raises(ValueError, match="DPGCORE_WORKERS must be a positive integer"):
            settings.workers()


def test_workers_per_job_share_the_cpus_out():
    cpus = len(os.sched_getaffinity(0))
    assert settings.workers_per_job(1) == cpus
    assert settings.workers_per_job(cpus) == 1 and settings.workers_per_job(10 * cpus) == 1  # never 0
    assert settings.workers_per_job(2) == max(1, cpus // 2)


def test_train_many_gives_the_same_records_one_at_a_time_here_and_two_at_once_in_processes():
    config = rl.TrainConfig(total_steps=1200, warmup_steps=400, eval_every=400, eval_episodes=2, progress=False)
    agents = {"ddpg": rl.ddpg_config(), "td3": rl.td3_config()}
    here = rl.train_many("InvertedPendulum-v5", agents, config, seeds=[3, 0], workers=1, progress=False)
    spawned = rl.train_many("InvertedPendulum-v5", agents, config, seeds=[3, 0], workers=2, progress=False)
    for name in agents:
        for a, b in zip(here[name], spawned[name]):
            assert a["seed"] == b["seed"] and a["eval_returns"] == b["eval_returns"]  # bit for bit


def _printing_master(folder):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("from dpgcore import settings\nprint('workers', settings.workers())")]
    folder.mkdir()
    nbformat.write(nb, folder / "00-workers.ipynb")


@pytest.mark.parametrize("chosen", [None, "3"])
def test_course_build_shares_the_cpus_between_notebooks_unless_the_user_chose(tmp_path, monkeypatch, chosen):
    if chosen is None:
        monkeypatch.delenv(settings.WORKERS_VAR, raising=False)
    else:
        monkeypatch.setenv(settings.WORKERS_VAR, chosen)
    _printing_master(tmp_path / "masters")
    [result] = build.build(tmp_path / "masters", tmp_path / "out", jobs=2)
    assert result.ok, result.error
    printed = "".join(nbformat.read(tmp_path / "out" / "00-workers.ipynb", as_version=4).cells[0].outputs[0]["text"])
    assert printed.strip() == f"workers {chosen or settings.workers_per_job(2)}"


def test_the_graders_seed_is_an_integer_in_range_refused_before_any_notebook_runs(monkeypatch, tmp_path):
    from dpgcore.course import grading

    monkeypatch.delenv(settings.GRADER_SEED_VAR, raising=False)
    assert settings.grader_seed() is None  # unset: the server draws a fresh one
    monkeypatch.setenv(settings.GRADER_SEED_VAR, " 7 ")
    assert settings.grader_seed() == 7
    for bad in ["-1", "1.5", "a", "", str(2**63)]:
        monkeypatch.setenv(settings.GRADER_SEED_VAR, bad)
        with pytest.raises(ValueError, match=r"DPGCORE_GRADER_SEED must be an integer in \[0, 2\*\*63\)"):
            settings.grader_seed()
        with pytest.raises(ValueError, match="DPGCORE_GRADER_SEED"):  # grade refuses before any notebook runs
            grading.grade(tmp_path, tmp_path, sandbox=False)
