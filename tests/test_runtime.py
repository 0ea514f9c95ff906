"""Process set-up (flapshell.runtime) and the disk caches of compiled code.

Compiled code is cached on disk: Numba's Biot-Savart kernels beside their source
(``cache=True``, here redirected by ``NUMBA_CACHE_DIR``) and JAX's executables in the flapshell
cache folder (``FLAPSHELL_CACHE_DIR``). A process that compiles (the first after an install or
a change of the code) and a later one that loads from the caches must compute the same
numbers bit for bit, or an optimization checkpointed by the first and resumed by the second is
not an exact resume. Regression check: two child processes share two empty cache folders; the
first compiles and writes them, the second only loads (the Numba kernels in the fast suite,
with a coupled run under ``-m slow``). With ``fastmath=True`` the Numba kernels
were not equal (velocities 5e-16 apart); ``biot_savart.FASTMATH`` leaves out ``reassoc``.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

SPLIT_ACROSS_WORKERS = True  # long tests without module fixtures (tests/conftest.py)

_CHILD = """
import sys
import time
import numpy as np
from flapshell.runtime import setup
setup()
import jax
from flapshell.aero import biot_savart as bs
from flapshell.config import Config, with_overrides
from flapshell.coupling import simulate_coupled

rng = np.random.default_rng(3)
P, n = rng.normal(size=(23, 3)), rng.normal(size=(23, 3))
a, b, g = rng.normal(size=(17, 3)), rng.normal(size=(17, 3)), rng.normal(size=17)
out = {}
for m in (False, True):
    out[f"v{m}"] = bs.segment_velocities(P, a, b, g, 1e-3, mirror=m)
    out[f"A{m}"] = bs.segment_normal_influence(P, n, a, b, 1e-3, mirror=m)
    out[f"grad{m}"] = bs.segment_velocity_gradients(P, a, b, g, 1e-3, mirror=m)[1]
    out[f"jvp{m}"] = bs.segment_velocities_jvp(P, a, b, g, 1e-3, m, n, a, b, g)[1]
    for k, x in enumerate(bs.segment_velocities_vjp(P, a, b, g, 1e-3, m, n)):
        out[f"vjp{m}{k}"] = x
    member = (rng.random(size=(2, 17)) < 0.5).astype(float)
    for k, x in enumerate(bs.segment_velocities_vjp_sets(P, a, b, g, 1e-3, m, np.stack([n, P]), member)):
        out[f"sets{m}{k}"] = x
    for k, x in enumerate(bs.segment_normal_influence_vjp(P, n, a, b, 1e-3, m, rng.normal(size=(23, 17)))):
        out[f"Avjp{m}{k}"] = x
if sys.argv[2] == "coupled":
    cfg = with_overrides(Config(), wing={"n_chord": 2, "n_span": 4}, time={"steps_per_cycle": 20, "n_cycles": 1})
    run = simulate_coupled(cfg, thickness=6e-4 * (1.0 + 0.1 * rng.standard_normal(16)))
    out["coupled_u"] = np.array([s.u for s in run.steps])
    out["coupled_gamma"] = np.array([s.gamma for s in run.steps])
np.savez(sys.argv[1], **out)
print("CACHE", jax.config.jax_compilation_cache_dir)
"""


@pytest.mark.parametrize("what", [
    "kernels",  # the Numba kernels: where a fast-math flag made the two differ
    pytest.param("coupled", marks=pytest.mark.slow),  # and a coupled run (JAX's cached executables)
])
def test_compiled_code_loaded_from_the_caches_equals_freshly_compiled(tmp_path, what):
    numba_cache, flapshell_cache = tmp_path / "numba", tmp_path / "flapshell"
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(NUMBA_CACHE_DIR=str(numba_cache), FLAPSHELL_CACHE_DIR=str(flapshell_cache))
    results = []
    for name in ("compiled", "cached"):
        path = tmp_path / f"{name}.npz"
        out = subprocess.run([sys.executable, "-c", _CHILD, str(path), what], env=env, check=True,
                             capture_output=True, text=True)
        assert f"CACHE {flapshell_cache / 'jax'}" in out.stdout
        results.append(np.load(path))
        if name == "compiled":  # the second process can only load what the first wrote
            assert any(numba_cache.rglob("*.nbc")), "the first process wrote no Numba cache"
            assert any((flapshell_cache / "jax").iterdir()), "the first process wrote no JAX cache"
    compiled, cached = results
    assert sorted(compiled.files) == sorted(cached.files)
    assert len(compiled.files) == {"kernels": 32, "coupled": 34}[what]
    for key in compiled.files:
        assert np.array_equal(compiled[key], cached[key]), key


_SETUP_CHILD = """
import os
from flapshell.runtime import cache_dir, setup
import jax
assert not jax.config.jax_enable_x64
setup()
setup()  # idempotent
print(jax.config.jax_enable_x64, jax.config.jax_compilation_cache_dir, cache_dir(), os.environ["OMP_WAIT_POLICY"])
"""


@pytest.mark.parametrize("env_value, expect", [
    ("none", "None None"),
    ("{tmp}/c", "{tmp}/c/jax {tmp}/c"),
])
def test_setup_switches_on_float64_and_the_cache_folder(tmp_path, env_value, expect):
    env = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "OMP_WAIT_POLICY")}
    env["FLAPSHELL_CACHE_DIR"] = env_value.format(tmp=tmp_path)
    out = subprocess.run([sys.executable, "-c", _SETUP_CHILD], env=env, check=True, capture_output=True,
                         text=True).stdout.split()
    assert out == ["True", *expect.format(tmp=tmp_path).split(), "PASSIVE"]


def test_setup_leaves_a_users_jax_cache_and_thread_policy_alone(tmp_path):
    env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "mine"), "OMP_WAIT_POLICY": "ACTIVE",
           "FLAPSHELL_CACHE_DIR": str(tmp_path / "c")}
    out = subprocess.run([sys.executable, "-c", _SETUP_CHILD], env=env, check=True, capture_output=True,
                         text=True).stdout.split()
    # JAX reads its own variable itself; flapshell does not override it
    assert out == ["True", str(tmp_path / "mine"), str(tmp_path / "c"), "ACTIVE"]


_BLAS_CHILD = """
import numpy  # its OpenBLAS is loaded before setup(), SciPy's after it
from flapshell.runtime import setup
setup()
import json
import scipy.sparse.linalg
import threadpoolctl
print(json.dumps(sorted(i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas")))
"""


def _blas_threads(env) -> list[int]:
    out = subprocess.run([sys.executable, "-c", _BLAS_CHILD], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS takes one thread on one core anyway")
def test_setup_gives_blas_one_thread_unless_the_user_set_a_count():
    from flapshell.runtime import BLAS_THREAD_VARIABLES
    env = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    counts = _blas_threads(env)
    assert len(counts) == 2 and counts == [1, 1]  # NumPy's OpenBLAS (loaded first) and SciPy's (after)
    assert _blas_threads({**env, "OPENBLAS_NUM_THREADS": "2"}) == [2, 2]


_XLA_CHILD = """
import os
import sys
if sys.argv[1] == "one":
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:1])
from flapshell.runtime import setup
setup()
import jax.numpy as jnp
assert float(jnp.ones(3).sum()) == 3.0  # XLA took the flags it was given
import json
print(json.dumps(os.environ.get("XLA_FLAGS")))
"""


def _xla_flags(cores: str, env) -> str | None:
    out = subprocess.run([sys.executable, "-c", _XLA_CHILD, cores], env=env, check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs a CPU affinity of two cores or more to compare with one")
def test_setup_runs_xla_without_its_thread_pool_on_one_core_only():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    assert _xla_flags("one", env) == "--xla_cpu_multi_thread_eigen=false"
    assert _xla_flags("all", env) is None
    mine = "--xla_cpu_multi_thread_eigen=true"
    assert _xla_flags("one", {**env, "XLA_FLAGS": mine}) == mine  # the user's choice is kept
    other = "--xla_cpu_enable_fast_min_max=false"
    assert _xla_flags("one", {**env, "XLA_FLAGS": other}) == f"{other} --xla_cpu_multi_thread_eigen=false"
