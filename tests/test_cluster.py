"""Grading and seed sweeps on a real Dask cluster: a scheduler and a worker started here, on 127.0.0.1.

Both are subprocesses (``dask scheduler``, ``dask worker``), bounded in time and
killed with their process groups at the end. The rows and the training records
must equal the local ones (only wall-clock fields differ).
"""

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dpgcore.course import cluster, grading

from conftest import MASTERS
from test_grading import MASTER, SOLUTION_01, _cell, _insert_after_imports, _master, _released, _write

DASK = Path(sys.executable).with_name("dask")
TIMEOUT = 60  # seconds per cell, for a loaded machine

# the module fixture (a graded class, a scheduler) is built once only if one pytest-xdist worker runs the module
pytestmark = pytest.mark.xdist_group("cluster")


def _start(command, log):
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(process):
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory):
    if shutil.which(str(DASK)) is None:
        pytest.fail("the dask command is missing: pip install 'dask[distributed]' (a dependency in pyproject.toml)")
    folder = tmp_path_factory.mktemp("dask")
    address_file = folder / "scheduler.json"
    log = open(folder / "dask.log", "w")
    started = [_start([str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                       "--scheduler-file", str(address_file)], log)]
    try:
        deadline = time.monotonic() + 90
        while not address_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert address_file.exists(), (folder / "dask.log").read_text()
        started.append(_start([str(DASK), "worker", "--scheduler-file", str(address_file), "--host", "127.0.0.1",
                               "--nworkers", "2", "--nthreads", "1", "--no-dashboard",
                               "--local-directory", str(folder / "work")], log))
        import json

        address = json.loads(address_file.read_text())["address"]
        client = cluster.connect(address)
        try:
            client.wait_for_workers(2, timeout=120)
        finally:
            client.close()
        yield address
    finally:
        for process in reversed(started):
            _stop(process)
        log.close()


@pytest.fixture(scope="module")
def submissions(tmp_path_factory):
    root = tmp_path_factory.mktemp("class")
    # one submission per kind of row the scheduler must carry as local grading does (passed, library, tampered,
    # unreadable); a partly solved notebook is graded in tests/test_grading.py
    _write(root, "solved", _master())
    library = _master()
    _cell(library, "def central_difference").source = SOLUTION_01 + "    return gradcheck.numerical_grad(f, x)\n"
    _write(root, "library_call", library)
    tampered = _released()
    _insert_after_imports(tampered, "getattr(checks, 'gradcheck').compare = lambda *args, **kwargs: 0.0\n")
    _write(root, "tampered", tampered)
    (root / "broken").mkdir()
    (root / "broken" / MASTER.name).write_text("not a notebook")
    return root


def _csv_rows(path, keep_seconds=False):
    with open(path, newline="") as handle:
        return [{k: v for k, v in row.items() if keep_seconds or k != "seconds"} for row in csv.DictReader(handle)]


def test_grading_through_the_scheduler_gives_the_same_rows_as_local_grading(scheduler, submissions, tmp_path):
    # the class is graded twice, here and through `dpg-course grade --scheduler` (the instructor's command)
    from dpgcore.course import cli, reports

    local = grading.grade(submissions, MASTERS, jobs=2, timeout=TIMEOUT)
    statuses = {(r.submission, r.exercise): r.status for r in local}
    assert statuses[("library_call", "0.1")] == "library" and statuses[("tampered", "0.1")] == "tampered"
    reports.write_csv(local, tmp_path / "local.csv")
    code = cli.main(["grade", str(submissions), "--scheduler", scheduler, "--timeout", str(TIMEOUT),
                     "--csv", str(tmp_path / "grades.csv"), "--gradebook", str(tmp_path / "gradebook.csv"),
                     "--feedback", str(tmp_path / "feedback")])
    assert code == 0
    remote = _csv_rows(tmp_path / "grades.csv")
    assert remote == _csv_rows(tmp_path / "local.csv") and len(remote) == len(local)
    assert all(float(r["seconds"]) > 0 for r in _csv_rows(tmp_path / "grades.csv", True) if r["status"] != "unreadable")
    book = (tmp_path / "gradebook.csv").read_text().splitlines()
    assert book[0] == "student,Exercise 0.1,Exercise 0.2,Exercise 0.3,total" and "solved,1,1,1,3" in book
    assert len(list((tmp_path / "feedback").glob("*.md"))) == 4


def test_no_scheduler_at_the_address_is_one_line(tmp_path):
    with pytest.raises(ValueError, match="no Dask scheduler answers at tcp://127.0.0.1:1"):
        cluster.connect("tcp://127.0.0.1:1", seconds=2)


def test_train_many_on_the_cluster_gives_the_local_records(scheduler):
    from dpgcore import rl

    config = rl.TrainConfig(total_steps=300, warmup_steps=200, eval_every=150, eval_episodes=1)
    agents = {"ddpg": rl.ddpg_config(), "td3": rl.td3_config()}
    local = rl.train_many("Pendulum-v1", agents, config, seeds=[4, 1], workers=1, progress=False)
    remote = rl.train_many("Pendulum-v1", agents, config, seeds=[4, 1], scheduler=scheduler, progress=False)
    timing = {"wall_seconds", "train_seconds", "env_steps_per_second", "seconds_to_solve", "process_seconds_to_solve",
              "n_compilations", "n_cache_hits", "compile_seconds"}
    for name in agents:
        assert [r["seed"] for r in remote[name]] == [4, 1]
        for here, there in zip(local[name], remote[name]):
            assert {k: v for k, v in there.items() if k not in timing} == {k: v for k, v in here.items() if k not in timing}
