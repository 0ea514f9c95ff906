"""The OpenMP wait policy of the compiled Biot-Savart kernels (flapshell.aero.biot_savart).

flapshell sets ``OMP_WAIT_POLICY=PASSIVE`` unless the user has set it, before Numba loads its
OpenMP threading layer; spin-waiting threads had halved the speed of a coupled run
(benchmarks/bench_threads.py). The runtime itself is asked, through libgomp's
``OMP_DISPLAY_ENV=VERBOSE``, how long its idle threads spin (``GOMP_SPINCOUNT``: 0 when
passive, 300000 by default, 3e10 when active): the check fails if the variable is set too late.
"""

import os
import subprocess
import sys

import pytest

_CHILD = """
import numpy as np
import numba
from flapshell.aero import biot_savart as bs
bs.segment_velocities(np.zeros((4, 3)), np.ones((2, 3)), 2 * np.ones((2, 3)), np.ones(2), 0.1, True)
print("LAYER", numba.threading_layer())
"""


def _child(env_policy):
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    env["OMP_DISPLAY_ENV"] = "VERBOSE"
    if env_policy is not None:
        env["OMP_WAIT_POLICY"] = env_policy
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=True)
    layer = [ln.split()[1] for ln in out.stdout.splitlines() if ln.startswith("LAYER")][0]
    return layer, out.stdout + out.stderr


@pytest.mark.parametrize("user, policy, spin", [(None, "PASSIVE", "0"), ("ACTIVE", "ACTIVE", "30000000000")])
def test_openmp_runtime_takes_passive_unless_the_user_chose(user, policy, spin):
    layer, text = _child(user)
    if layer != "omp":
        pytest.skip(f"Numba's threading layer is {layer!r}, not OpenMP")
    assert f"OMP_WAIT_POLICY = '{policy}'" in text
    assert f"GOMP_SPINCOUNT = '{spin}'" in text
