"""Round-off of the compiled Biot-Savart kernels does not depend on where they were compiled.

The kernels are cached on disk (``cache=True``). A process that compiles them (the first after
an install or a change of the module) and a later one that loads them from the cache must
compute bit for bit the same numbers, or an optimization checkpointed by the first and
resumed by the second is not an exact resume. With ``fastmath=True`` they were not (velocities
5e-16 apart, a coupled run's C_T in the 16th digit); ``biot_savart.FASTMATH`` leaves out
``reassoc``. Regression check: two child processes share one empty cache folder.
"""

import os
import subprocess
import sys

import numpy as np

_CHILD = """
import sys
import numpy as np
from flapshell.aero import biot_savart as bs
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
np.savez(sys.argv[1], **out)
"""


def test_kernels_loaded_from_the_cache_equal_freshly_compiled_ones(tmp_path):
    cache = tmp_path / "numba_cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    results = []
    for name in ("compiled", "cached"):
        path = tmp_path / f"{name}.npz"
        subprocess.run([sys.executable, "-c", _CHILD, str(path)], env=env, check=True,
                       capture_output=True, text=True)
        results.append(np.load(path))
        if name == "compiled":  # the second process can only load what the first wrote
            assert any(cache.rglob("*.nbc")), "the first process wrote no Numba cache"
    compiled, cached = results
    assert sorted(compiled.files) == sorted(cached.files) and len(compiled.files) == 32
    for key in compiled.files:
        assert np.array_equal(compiled[key], cached[key]), key
