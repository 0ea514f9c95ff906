"""Shared by the fault-injection tests: a short optimization on the fake physics, through the
``optimize`` command, and what an uninterrupted run and a recovered one must share.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
from pathlib import Path

import numpy as np
from fake_physics import WarmFakePhysics

from flapshell.animation import AnimationInfo
from flapshell.cli.optimize import add_parsers

#: the coarse run of every fault test: case 1, max-thrust, 7 iterations (4 before a resume)
COARSE_TOML = "[wing]\nn_span = 8\nn_chord = 4\n[time]\nsteps_per_cycle = 20\nn_cycles = 2\n"
MAX_ITER, PART_ITER = 7, 4


def placeholder_figures(setattr=setattr) -> None:
    """Let the optimize and reproduce commands draw their figures as a few bytes each, written
    where the figure goes (``setattr``: ``monkeypatch.setattr`` in a test). Drawing them is
    90 % of a resume on the fake physics; what the fault tests check is which files survive,
    and the figures themselves are tested in test_commands and test_reproduce (the thickness
    animation in tests/test_animation.py).
    """
    from flapshell.optimize import figures

    def placeholder(*args, **kwargs):
        (path,) = [a for a in args if isinstance(a, (str, Path)) and str(a).endswith(".png")]
        Path(path).write_bytes(b"placeholder figure\n")

    def placeholder_animation(mesh, designs, path, *args, **kwargs):
        Path(path).write_bytes(b"placeholder animation\n")
        return AnimationInfo(Path(path).name, "mp4", len(designs), (320, 192), 4.0, 0.0)

    for name in ("plot_convergence", "plot_thickness_maps", "plot_thickness_grid", "plot_phase", "plot_tip_comparison"):
        setattr(figures, name, placeholder)
    setattr(figures, "animate_thickness_history", placeholder_animation)


def optimize_argv(out: Path, config: Path, max_iter: int = MAX_ITER, resume: bool = False) -> list[str]:
    argv = ["optimize", "--case", "1", "--problem", "max-thrust", "--max-iter", str(max_iter),
            "--config", str(config), "--out", str(out), "--quiet"]
    return argv + ["--resume"] if resume else argv


def run_cli(argv: list[str], fp) -> int:
    """The ``optimize``/``reproduce`` command on the fake physics ``fp``; the exit status."""
    parser = argparse.ArgumentParser(prog="flapshell")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parsers(sub, evaluate=fp.evaluate, forward=fp.forward)
    args = parser.parse_args(argv)
    return args.func(args)


def make_runs(root: Path) -> dict:
    """``config``: the coarse config file; ``ref``: an uninterrupted run of MAX_ITER
    iterations; ``part``: the same run stopped after PART_ITER (a resume continues it);
    ``received``: the warm starts the reference's evaluations got. They are drawn with the
    real figures, which the fingerprint leaves out, so a run with placeholders equals them.
    """
    config = root / "coarse.toml"
    config.write_text(COARSE_TOML)
    ref_fp = WarmFakePhysics()
    assert run_cli(optimize_argv(root / "ref", config), ref_fp) == 0
    assert run_cli(optimize_argv(root / "part", config, PART_ITER), WarmFakePhysics()) == 0
    return {"config": config, "ref": root / "ref", "part": root / "part", "received": ref_fp.received}


def fingerprint(out: Path) -> dict:
    """What a resumed run must share with the uninterrupted one, bit for bit: the checkpoint's
    history, settings, problem record and every iteration file, the thickness file, the
    convergence table and the summary less its timing.
    """
    ckpt = out / "checkpoint"
    fp = {name: (ckpt / name).read_bytes() for name in ("history.csv", "settings.json", "problem.json")}
    for f in sorted((ckpt / "iterations").glob("iter_*.npz")):
        with np.load(f) as z:
            fp[f.name] = {k: (z[k].dtype.str, z[k].shape, z[k].tobytes()) for k in z.files}
    fp["thickness.csv"] = (out / "thickness.csv").read_bytes()
    fp["convergence.csv"] = (out / "convergence.csv").read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    summary.pop("timing")
    fp["summary.json"] = summary
    return fp


def damage(path: Path, how: str, seed: int = 0) -> None:
    """Damage ``path``: "truncate" (to half its size, 1000 bytes at most), "garbage" (random
    bytes of its size) or "delete" (a folder with its files).
    """
    if how == "delete":
        shutil.rmtree(path) if path.is_dir() else path.unlink()
        return
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[:min(1000, len(data) // 2)])
    elif how == "garbage":
        path.write_bytes(random.Random(seed).randbytes(len(data)))
    else:
        raise ValueError(f"how = {how!r}: truncate, garbage or delete")


def last_iteration_file(out: Path) -> Path:
    return sorted((out / "checkpoint" / "iterations").glob("iter_*.npz"))[-1]


def resume_in_child(out: str, config: str, delay: float, kill_at: int | None = None) -> None:
    """The work of a kill test's child: the coarse run resumed (or started) in ``out`` on the
    fake physics, ``delay`` s per evaluation, figures as placeholders, killed at commit point
    ``kill_at`` if given (kill_tools).
    """
    import sys

    from kill_tools import arm, ready

    from flapshell.runtime import setup

    setup()
    placeholder_figures()
    if kill_at is not None:
        arm(kill_at, out)
    ready()
    sys.exit(run_cli(optimize_argv(Path(out), Path(config), resume=True), WarmFakePhysics(delay=delay)))
