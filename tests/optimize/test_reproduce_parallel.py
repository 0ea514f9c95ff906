"""reproduce() on local processes and on a Dask LocalCluster: the same optima as in this
process, bit for bit, also when a worker is killed in the middle of an optimization (its job
runs again and resumes from the checkpoint). On the fake physics (fake_physics.py), so that
the check is of the jobs and the folders, not of the solver's time.
"""

import os
import signal
from dataclasses import dataclass
from pathlib import Path

import pytest
from fake_physics import FakePhysics
from fault_tools import placeholder_figures

from flapshell.optimize.reproduce import reproduce
from flapshell.parallel import Workers

SPLIT_ACROSS_WORKERS = True
MAX_ITER = 5


@dataclass
class KillOncePhysics(FakePhysics):
    """The fake physics, whose evaluation number ``kill_at`` of a job kills its process the
    first time any job gets there (``marker`` records it).
    """

    marker: str = ""
    kill_at: int = 3

    def evaluate(self, cfg, thickness, *, case=None, functions=("CT", "CP", "eta", "mass"), progress=None,
                 stress_scale=None):
        if self.calls == 0:  # a worker process draws placeholders, as the tests here do
            placeholder_figures()
        if self.calls + 1 == self.kill_at and not Path(self.marker).exists():
            Path(self.marker).write_text(f"killed process {os.getpid()}")
            os.kill(os.getpid(), signal.SIGKILL)
        return super().evaluate(cfg, thickness, case=case, functions=functions, progress=progress,
                                stress_scale=stress_scale)


def _optima(folder: Path) -> dict:
    return {p: (folder / "case1" / p / "thickness.csv").read_bytes() for p in ("max-thrust", "min-power")}


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    fp = FakePhysics()
    s = reproduce(out, quick=True, max_iter=MAX_ITER, evaluate=fp.evaluate, forward=fp.forward, cases=(1,))
    return out, s


@pytest.mark.parametrize("workers", [Workers(2), Workers(2, "local")], ids=["processes", "dask"])
def test_a_killed_worker_resumes_and_the_optima_are_the_serial_ones(tmp_path, serial, workers):
    if workers.scheduler is not None:
        pytest.importorskip("distributed")
    out_serial, s_serial = serial
    kp = KillOncePhysics(marker=str(tmp_path / "killed"))
    lines = []
    s = reproduce(tmp_path / "run", quick=True, max_iter=MAX_ITER, evaluate=kp.evaluate, forward=kp.forward,
                  cases=(1,), workers=workers, progress=lines.append)
    assert (tmp_path / "killed").read_text().startswith("killed process")
    assert any("resumed after iteration 2" in line for line in lines), lines
    assert _optima(tmp_path / "run") == _optima(out_serial)
    for key, run in s["runs"].items():
        assert "failed" not in run
        assert run["optimum"] == s_serial["runs"][key]["optimum"], key
    assert s["workers"] == workers.describe()
