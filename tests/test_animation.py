"""Animations (flapshell.animation): the last cycle of a flexible or rigid run, written into
the results folder as an MP4 (H.264, yuv420p) or, without imageio-ffmpeg, a GIF; the
thickness map over the MMA iterations of an optimization; the --animate flags.

Every animation is read back: its frame count (one frame per step of the last cycle, one
per completed MMA iteration) and its frame size (640 x 352 and 320 x 192 pixels).
"""

import importlib.util
import json
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from flapshell import animation, runs
from flapshell.cli import main
from flapshell.config import Config, with_overrides
from flapshell.mesh import clamped_nodes, wing_mesh
from flapshell.optimize import figures
from flapshell.optimize.case import optimize_case

#: the coarse run of these tests: 4 x 2 panels, 2 cycles of 12 steps
CFG = with_overrides(Config(), wing={"n_span": 4, "n_chord": 2}, time={"steps_per_cycle": 12, "n_cycles": 2})
N = CFG.time.steps_per_cycle
CYCLE_SIZE = (640, 352)  # (width, height): 8 x 4.4 in at 80 dpi
HISTORY_SIZE = (320, 192)  # 4 x 2.4 in at 80 dpi
COARSE_TOML = "[wing]\nn_span = 4\nn_chord = 2\n[time]\nsteps_per_cycle = 12\nn_cycles = 2\n"

needs_mp4 = pytest.mark.skipif(not animation.mp4_available(), reason="imageio-ffmpeg not installed")


def mp4_frames(path: Path) -> tuple[int, tuple[int, int], dict]:
    """Frame count, (width, height) and metadata of an MP4, decoded frame by frame."""
    import imageio.v2 as imageio

    with warnings.catch_warnings():  # ffmpeg is a child process (fork + exec), as in flapshell.animation
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        with imageio.get_reader(path) as r:
            meta = r.get_meta_data()
            shapes = [f.shape for f in r]
    (shape,) = set(shapes)
    assert shape[2] == 3
    return len(shapes), (shape[1], shape[0]), meta


def gif_frames(path: Path) -> tuple[int, tuple[int, int]]:
    with Image.open(path) as im:
        return im.n_frames, im.size


def no_gif(monkeypatch):
    monkeypatch.setattr(animation, "mp4_available", lambda: False)


@pytest.fixture(scope="module")
def flexible(tmp_path_factory):
    """The coarse flexible run with the von Mises animation, and its folder."""
    out = tmp_path_factory.mktemp("flex") / "run"
    t0 = time.perf_counter()
    res = runs.run_flexible(CFG, out=out, animate=True, animate_color="von-mises")
    return res, out, time.perf_counter() - t0


@needs_mp4
def test_flexible_run_writes_the_last_cycle(flexible):
    res, out, wall = flexible
    n, size, meta = mp4_frames(out / "animation.mp4")
    assert n == N and size == CYCLE_SIZE
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    rec = json.loads((out / "summary.json").read_text())["animation"]
    assert rec == json.loads(json.dumps(res.summary["animation"]))
    assert rec["file"] == "animation.mp4" and rec["format"] == "mp4" and rec["frames"] == N
    assert rec["size"] == list(CYCLE_SIZE) and rec["color"] == "von-mises" and rec["note"] == ""
    # the colours are the stresses von_mises_summary reports: the same peak over the last cycle
    assert rec["color_scale_max_Pa"] == pytest.approx(res.summary["max_von_mises_last_cycle_Pa"], rel=1e-12)
    assert not (out / "animation.gif").exists()
    assert sorted(p.name for p in out.parent.iterdir()) == ["run"]  # the atomic folder, nothing beside it
    print(f"flexible von-mises: {n} frames {size}, animation {rec['write_time_s']:.2f} s of a {wall:.1f} s run")


def test_gif_fallback_of_a_rigid_run(tmp_path, monkeypatch, caplog):
    no_gif(monkeypatch)
    out = tmp_path / "rigid"
    with caplog.at_level(logging.WARNING, logger="flapshell.animation"):
        res = runs.run_rigid(CFG, out=out, animate=True)
    assert gif_frames(out / "animation.gif") == (N, CYCLE_SIZE)
    assert not (out / "animation.mp4").exists()
    rec = res.summary["animation"]
    assert rec["format"] == "gif" and rec["frames"] == N and "imageio-ffmpeg is not installed" in rec["note"]
    assert json.loads((out / "summary.json").read_text())["animation"]["note"] == rec["note"]
    assert "imageio-ffmpeg is not installed" in caplog.text
    print(f"rigid GIF: {N} frames in {rec['write_time_s']:.2f} s, {(out / 'animation.gif').stat().st_size} bytes")


@needs_mp4
def test_simulate_animate_flag(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(COARSE_TOML)
    out = tmp_path / "flex"
    assert main(["simulate", "--config", str(cfg), "--animate", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert f"animation: animation.mp4 ({N} frames, 640 x 352" in text
    assert mp4_frames(out / "animation.mp4")[:2] == (N, CYCLE_SIZE)
    rec = json.loads((out / "summary.json").read_text())["animation"]
    assert rec["color"] == "pressure"
    out = tmp_path / "rigid"
    assert main(["simulate", "--rigid", "--config", str(cfg), "--animate", "--animate-color", "pressure",
                 "--out", str(out), "--quiet"]) == 0
    assert mp4_frames(out / "animation.mp4")[:2] == (N, CYCLE_SIZE)
    assert not (tmp_path / "plain").exists()
    assert main(["simulate", "--rigid", "--config", str(cfg), "--out", str(tmp_path / "plain"), "--quiet"]) == 0
    assert not list((tmp_path / "plain").glob("animation.*"))  # only when asked for


def test_bad_color_flag_is_a_usage_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--animate", "--animate-color", "stress", "--out", str(tmp_path / "never")])
    assert e.value.code == 2 and "invalid choice: 'stress'" in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("argv, needle", [
    (["--in-vacuo", "--animate"], "--animate needs the aerodynamics"),
    (["--animate-color", "pressure"], "--animate-color needs --animate"),
    (["--rigid", "--animate", "--animate-color", "von-mises"], "a rigid wing has no stress"),
])
def test_animate_flags_that_do_not_go_together(tmp_path, capsys, monkeypatch, argv, needle):
    def no_work(*args, **kwargs):
        raise AssertionError("a run started")

    for name in ("run_rigid", "run_flexible", "run_in_vacuo"):
        monkeypatch.setattr(runs, name, no_work)
    assert main(["simulate", *argv, "--out", str(tmp_path / "never"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and err.count("\n") == 0
    assert not (tmp_path / "never").exists()


def test_bad_color_in_the_api_is_a_value_error_before_any_work(tmp_path, monkeypatch):
    def no_work(*args, **kwargs):
        raise AssertionError("a simulation started")

    monkeypatch.setattr(runs, "simulate_coupled", no_work)
    monkeypatch.setattr(runs, "march", no_work)
    with pytest.raises(ValueError, match=r"animate_color = 'stress' is not one of 'pressure', 'von-mises'"):
        runs.run_flexible(CFG, out=tmp_path / "a", animate=True, animate_color="stress")
    with pytest.raises(ValueError, match="animate_color = 'stress'"):
        runs.run_rigid(CFG, out=tmp_path / "b", animate=True, animate_color="stress")
    with pytest.raises(ValueError, match="animate_color = 'von-mises' needs a flexible run"):
        runs.run_rigid(CFG, out=tmp_path / "c", animate=True, animate_color="von-mises")
    with pytest.raises(ValueError, match="color = 'Pressure'"):
        animation.animate_cycle(tmp_path, np.zeros((0, 3), int), [{}], {"t_over_T": [0.0]}, color="Pressure")
    assert not list(tmp_path.iterdir())


def test_write_animation_checks_its_frames(tmp_path):
    a, b = np.zeros((16, 32, 3), np.uint8), np.zeros((18, 32, 3), np.uint8)
    with pytest.raises(ValueError, match="frames differ in size"):
        animation.write_animation([a, b], tmp_path / "x.mp4", 4)
    with pytest.raises(ValueError, match="uint8"):
        animation.write_animation([a.astype(float)], tmp_path / "y.mp4", 4)
    with pytest.raises(ValueError, match="no frames"):
        animation.write_animation([], tmp_path / "z.mp4", 4)


def _designs(n: int):
    mesh = wing_mesh(with_overrides(Config(), wing={"n_span": 8, "n_chord": 4}).wing)
    rng = np.random.default_rng(1)
    return mesh, [(k, rng.uniform(0.1e-3, 2.6e-3, mesh.n_elements)) for k in range(n)]


@needs_mp4
def test_thickness_history_mp4(tmp_path):
    mesh, designs = _designs(5)
    info = figures.animate_thickness_history(mesh, designs, tmp_path / "th.mp4", (0.1, 2.6),
                                             clamped=clamped_nodes(mesh, 1), title="case 1")
    assert (info.file, info.format, info.frames, info.size) == ("th.mp4", "mp4", 5, HISTORY_SIZE)
    assert mp4_frames(tmp_path / "th.mp4")[:2] == (5, HISTORY_SIZE)


def test_thickness_history_gif(tmp_path, monkeypatch):
    no_gif(monkeypatch)
    mesh, designs = _designs(5)
    info = figures.animate_thickness_history(mesh, designs, tmp_path / "th.mp4", (0.1, 2.6))
    assert (info.file, info.format) == ("th.gif", "gif")
    assert gif_frames(tmp_path / "th.gif") == (5, HISTORY_SIZE)
    assert not (tmp_path / "th.mp4").exists()


def _fake_physics():
    path = Path(__file__).parent / "optimize" / "fake_physics.py"
    spec = importlib.util.spec_from_file_location("_animation_fake_physics", path)
    mod = sys.modules.setdefault(spec.name, importlib.util.module_from_spec(spec))
    if not hasattr(mod, "FakePhysics"):
        spec.loader.exec_module(mod)
    return mod.FakePhysics()


@pytest.mark.parametrize("mp4", [pytest.param(True, marks=needs_mp4), False])
def test_optimization_writes_the_thickness_history(tmp_path, monkeypatch, mp4):
    """One frame per completed MMA iteration: iteration 0 is the uniform start, the last the
    optimum; written to a temporary name and moved into place; the other format of an older
    run is removed.
    """
    if not mp4:
        no_gif(monkeypatch)
    fp = _fake_physics()
    cfg = with_overrides(Config(), wing={"n_span": 8, "n_chord": 4}, time={"steps_per_cycle": 20, "n_cycles": 2})
    out = tmp_path / "opt"
    out.mkdir()
    stale = out / ("thickness_history.gif" if mp4 else "thickness_history.mp4")
    stale.write_bytes(b"an older run's\n")
    t0 = time.perf_counter()
    res = optimize_case(cfg, 1, "max-thrust", out, max_iter=6, evaluate=fp.evaluate, forward=fp.forward)
    wall = time.perf_counter() - t0
    iterations = res.summary["iterations"]
    assert 2 <= iterations <= 6
    name = out / ("thickness_history.mp4" if mp4 else "thickness_history.gif")
    count, size = mp4_frames(name)[:2] if mp4 else gif_frames(name)
    assert (count, size) == (iterations, HISTORY_SIZE)
    assert not stale.exists() and not list(out.glob(".thickness_history*"))
    print(f"optimization ({'mp4' if mp4 else 'gif'}): {iterations} iterations, {count} frames, {wall:.2f} s")
