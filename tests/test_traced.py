"""Traced programs kept on disk (flapshell.traced): a later process calls the program read
back without tracing the function, and computes the same bits as the process that traced it,
and as a process without the cache; a damaged program file is traced again.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

_CHILD = """
import json, os, sys
if os.environ.get("NO_FLATBUFFERS"):  # as if it were not installed
    sys.modules["flatbuffers"] = None
from typing import NamedTuple
import numpy as np
from flapshell.runtime import setup
setup()
import jax, jax.numpy as jnp
from flapshell.traced import register_pytree, stored_jit

traces = []

@register_pytree
class Pair(NamedTuple):
    a: jax.Array
    b: jax.Array

@stored_jit(name="test.tangent")
def tangent(p, x, *, scale):
    traces.append(1)
    f = lambda a, b, y: jnp.sin(a * y) * jnp.exp(-b * y**2) + jnp.tanh(y) ** 3
    return scale * jax.vmap(jax.jacfwd(f, argnums=2))(p.a, p.b, x), jnp.sum(f(p.a, p.b, x))

rng = np.random.default_rng(1)
p = Pair(jnp.asarray(rng.normal(size=(7, 3))), jnp.asarray(rng.random(size=(7, 3))))
x = jnp.asarray(rng.normal(size=(7, 3)))
jac, total = tangent(p, x, scale=2.0)
jac2, _ = tangent(p, x + 1.0, scale=2.0)  # the same signature: no second trace
np.savez(sys.argv[1], jac=np.asarray(jac), total=np.asarray(total), jac2=np.asarray(jac2))
print(json.dumps({"traces": len(traces)}))
"""


def _run(tmp_path, name, cache, **extra_env):
    env = dict(os.environ, FLAPSHELL_CACHE_DIR=str(cache), **extra_env)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", _CHILD, str(tmp_path / f"{name}.npz")], env=env,
                         check=True, capture_output=True, text=True)
    with np.load(tmp_path / f"{name}.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return json.loads(out.stdout.splitlines()[-1])["traces"], arrays, out.stderr


def _equal(a, b):
    return all(np.array_equal(a[k], b[k]) for k in a)


def test_a_later_process_calls_the_stored_program_without_tracing_and_computes_the_same_bits(tmp_path):
    cache = tmp_path / "cache"
    traces, first, _ = _run(tmp_path, "first", cache)
    assert traces == 1
    (program,) = (cache / "traced").rglob("test.tangent-*.bin")
    traces, later, _ = _run(tmp_path, "later", cache)
    assert traces == 0 and _equal(first, later)
    traces, uncached, _ = _run(tmp_path, "uncached", "none")
    assert traces == 1 and _equal(first, uncached)
    assert not (tmp_path / "none").exists()

    # the values themselves, against the derivative in closed form
    rng = np.random.default_rng(1)
    a, b, x = rng.normal(size=(7, 3)), rng.random(size=(7, 3)), rng.normal(size=(7, 3))
    f = np.sin(a * x) * np.exp(-b * x**2) + np.tanh(x) ** 3
    df = (a * np.cos(a * x) - 2 * b * x * np.sin(a * x)) * np.exp(-b * x**2) \
        + 3 * np.tanh(x) ** 2 * (1 - np.tanh(x) ** 2)
    assert first["jac"].shape == (7, 3, 3)
    np.testing.assert_allclose(np.einsum("ijj->ij", first["jac"]), 2.0 * df, rtol=1e-13)
    np.testing.assert_array_equal(first["jac"] - np.einsum("ijj->ij", first["jac"])[:, :, None] * np.eye(3), 0.0)
    assert first["total"] == pytest.approx(f.sum(), rel=1e-13)


def test_a_damaged_program_file_is_traced_again_with_a_warning(tmp_path):
    cache = tmp_path / "cache"
    _, first, _ = _run(tmp_path, "first", cache)
    (program,) = (cache / "traced").rglob("test.tangent-*.bin")
    program.write_bytes(program.read_bytes()[:100])
    traces, again, err = _run(tmp_path, "again", cache)
    assert traces == 1 and _equal(first, again)
    assert "cannot be read back" in err and program.name in err
    traces, _, _ = _run(tmp_path, "after", cache)  # written again, whole
    assert traces == 0


def test_without_serialization_the_program_is_not_kept_and_computes_the_same_bits(tmp_path):
    """jax.export serializes with flatbuffers: without it, every process traces (with a
    warning) and still calls the exported program.
    """
    _, first, _ = _run(tmp_path, "first", tmp_path / "cache")
    traces, bare, err = _run(tmp_path, "bare", tmp_path / "bare", NO_FLATBUFFERS="1")
    assert traces == 1 and _equal(first, bare)
    assert "not kept" in err and not list((tmp_path / "bare" / "traced").rglob("*.bin"))


def test_the_programs_of_another_code_version_are_removed_once_unused_for_30_days(tmp_path):
    traced = tmp_path / "cache" / "traced"
    stale, recent = traced / "0", traced / "1"
    for folder in (stale, recent):
        folder.mkdir(parents=True)
        (folder / "structure.x-0.bin").write_bytes(b"an older program")
    month = 31 * 86400
    os.utime(stale, (stale.stat().st_atime - month, stale.stat().st_mtime - month))
    _run(tmp_path, "first", tmp_path / "cache")
    assert not stale.exists() and (recent / "structure.x-0.bin").is_file()
    (current,) = [p for p in traced.iterdir() if p != recent]
    assert list(current.glob("test.tangent-*.bin"))
