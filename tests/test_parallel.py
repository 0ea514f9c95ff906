"""flapshell.parallel: jobs in this process, on pinned local processes and on a Dask
LocalCluster give the same results; a job whose process dies is run again; bad input is
refused before any work. The sweep over a real coarse run is the end-to-end check: its table
is the same, bit for bit, wherever the points ran.
"""

import csv
import json
import os
from pathlib import Path

import pytest
from parallel_jobs import die_once, fail, square, where

from flapshell.cli import main
from flapshell.parallel import Job, JobLost, Workers, core_shares, run_jobs

SPLIT_ACROSS_WORKERS = True


def test_workers_validate_before_any_work():
    with pytest.raises(ValueError, match="workers = 0 must be an integer >= 1"):
        Workers(0)
    with pytest.raises(ValueError, match="scheduler = 'cluster' must be 'local'"):
        Workers(2, "cluster")
    with pytest.raises(ValueError, match="retries = -1"):
        Workers(2, retries=-1)
    with pytest.raises(ValueError, match="job keys must be unique"):
        run_jobs([Job("a", square, (1,)), Job("a", square, (2,))], Workers(2))


def test_core_shares_deal_out_the_cores():
    assert core_shares(2, [0, 1]) == [[0], [1]]
    assert core_shares(2, [0, 1, 2, 3, 4]) == [[0, 1, 2], [3, 4]]
    assert core_shares(3, [0, 1]) == [[0], [1], [0]]


def test_serial_and_local_processes_agree_and_processes_are_pinned():
    jobs = [Job(str(k), square, (k,)) for k in range(5)]
    done = []
    assert run_jobs(jobs, Workers(), done=lambda key, r: done.append(key)) == {str(k): k * k for k in range(5)}
    assert done == [str(k) for k in range(5)]
    assert run_jobs(jobs, Workers(2)) == {str(k): k * k for k in range(5)}
    info = run_jobs([Job(str(k), where, (k,)) for k in range(4)], Workers(2))
    assert {r["pid"] for r in info.values()} != {os.getpid()}
    n = len(os.sched_getaffinity(0))
    for r in info.values():  # each process on its share of the cores, its libraries told so
        assert len(r["cores"]) == max(1, n // 2)
        assert r["omp"] == r["numba"] == str(max(1, n // 2))
        # set up after pinning: XLA without its thread pool on a one-core share (runtime.xla_policy)
        assert (r["xla"] == "--xla_cpu_multi_thread_eigen=false") == (len(r["cores"]) == 1)


def test_a_dead_local_process_has_its_job_run_again(tmp_path):
    marker = tmp_path / "marker"
    out = run_jobs([Job("a", die_once, (str(marker), 7)), Job("b", square, (3,))], Workers(2))
    assert out == {"a": 7, "b": 9} and marker.read_text() == "killed"
    marker.unlink()
    with pytest.raises(JobLost, match="job 'a': its worker process died 1 times .retries = 0"):
        run_jobs([Job("a", die_once, (str(marker), 7))], Workers(2, retries=0))


def test_a_job_error_is_raised_after_the_others_finish():
    with pytest.raises(ValueError, match="job 1 fails"):
        run_jobs([Job("0", square, (0,)), Job("1", fail, (1,))], Workers(2))


# ----------------------------------------------------------------------------------------
# The sweep command, end to end on a real coarse run
# ----------------------------------------------------------------------------------------

COARSE = ["--cycles", "2", "--steps-per-cycle", "12"]
COARSE_TOML = "[wing]\nn_span = 4\nn_chord = 2\n"


def _table(folder: Path) -> list[dict]:
    """sweep.csv without its timing column."""
    with open(folder / "sweep.csv") as f:
        return [{k: v for k, v in row.items() if k != "wall_time_s"} for row in csv.DictReader(f)]


def _sweep(tmp_path: Path, name: str, *extra: str) -> Path:
    cfg = tmp_path / "coarse.toml"
    cfg.write_text(COARSE_TOML)
    out = tmp_path / name
    argv = ["sweep", "--case", "1", "--config", str(cfg), *COARSE, "--set", "kinematics.omega=35,40",
            "--set", "flow.velocity=5", "--out", str(out), "--quiet", *extra]
    assert main(argv) == 0
    return out


def test_sweep_is_the_same_in_this_process_and_on_a_dask_cluster(tmp_path):
    pytest.importorskip("distributed")
    serial = _sweep(tmp_path, "serial", "--workers", "1")
    rows = _table(serial)
    assert [(r["kinematics.omega"], r["flow.velocity"]) for r in rows] == [("35.0", "5.0"), ("40.0", "5.0")]
    assert all(float(r["CT_ave"]) > 0 and r["failed"] == "" for r in rows)
    # each point is the run `simulate` makes of its config
    assert main(["simulate", "--case", "1", "--config", str(tmp_path / "coarse.toml"), *COARSE,
                 "--out", str(tmp_path / "one"), "--quiet"]) == 0
    one = (tmp_path / "one" / "summary.json").read_text()
    assert json.loads(one)["CT_ave"] == float(rows[1]["CT_ave"])  # omega 40, U 5: the defaults
    # local processes are checked on the fake physics (tests/optimize/test_reproduce_parallel.py)
    assert _table(_sweep(tmp_path, "dask", "--workers", "2", "--scheduler", "local")) == rows
    assert (serial / "sweep_kinematics.omega.png").stat().st_size > 1000
    assert not (serial / "sweep_flow.velocity.png").exists()  # one value: nothing to draw against
    # run again: every point is read back, nothing is run
    again = _sweep(tmp_path, "serial", "--workers", "1")
    assert _table(again) == rows
    summary = json.loads((again / "summary.json").read_text())
    assert all(r["reused"] for r in summary["rows"])


def test_sweep_refuses_bad_settings_before_any_work(tmp_path, capsys):
    out = tmp_path / "s"
    cases = [
        (["--set", "kinematics.frequency=30,40"], "'kinematics.frequency' is not a configuration key; allowed: case"),
        (["--set", "flow.velocity=4,x"], "--set flow.velocity: 'x' is not a number"),
        (["--set", "flow.velocity=-1,5"], "sweep point flow.velocity=-1.0: flow.velocity = -1.0 is outside"),
        (["--set", "wing.n_span=4,4"], "--set wing.n_span: a value is given twice"),
        (["--set", "flow.velocity=4", "--set", "flow.velocity=5"], "each key may be swept once"),
        (["--set", "velocity"], "--set takes KEY=V1,V2"),
        (["--set", "flow.velocity=4", "--scheduler", "nowhere"], "--scheduler must be 'local'"),
        (["--set", "flow.velocity=4", "--workers", "0"], "--workers must be >= 1"),
    ]
    for argv, message in cases:
        try:
            status = main(["sweep", *argv, "--out", str(out), "--quiet"])
        except SystemExit as exc:  # argparse
            status = exc.code
        assert status == 2, argv
        assert message in capsys.readouterr().err, argv
    assert not out.exists()
