"""SIGKILL of ``simulate``, ``gradient`` and ``verify`` over a previous results folder (docs/
optimize.md, "What survives what"): the folder is the previous one unchanged or the new one
complete, never a mix; killed between the two renames of the swap, the previous folder waits
beside it (``.<name>.old-<pid>``) and the next write moves it back; the next run completes and
leaves no temporary folder behind.

The child (kill_tools) kills itself just before commit point 0 (moving the previous folder
aside) or 1 (moving the new one in), or is killed at a random moment of its work.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from kill_tools import finish, spawn

from flapshell.cli import main
from flapshell.io import read_results, results_folder
from flapshell.verification import aero, suite

TINY = "[wing]\nn_span = 4\nn_chord = 2\n[time]\nsteps_per_cycle = 20\nn_cycles = 1\n"

#: command: (arguments but --out, whether verify runs its aero cases only)
COMMANDS = {
    "simulate-rigid": (["simulate", "--rigid", "--quiet"], False),
    "simulate": (["simulate", "--quiet"], False),
    "gradient": (["gradient", "--quiet"], False),
    "verify": (["verify", "--quick", "--quiet"], True),
}
WORK = 1.0  # s: each command works longer than this after its set-up (the random kill's span)


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _complete(command: str, folder: Path) -> None:
    """The folder reads back as the command's results, whole."""
    if command == "verify":
        assert json.loads((folder / "verification.json").read_text())
        assert json.loads((folder / "timings.json").read_text())
    else:
        read_results(folder)
        assert (folder / ("gradient.csv" if command == "gradient" else "history.csv")).is_file()


def _beside(out: Path) -> list[Path]:
    return sorted(out.parent.glob(f".{out.name}.*"))


def _argv(command: str, tmp_path: Path, out: Path) -> list[str]:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    args = COMMANDS[command][0]
    return args + (["--out", str(out)] if command == "verify" else ["--config", str(cfg), "--out", str(out)])


def _run(command, argv, out, kill_at=None, kill_after=None):
    code = (f"import kill_tools; kill_tools.run_main_in_child({argv!r}, {kill_at}, {str(out)!r}, "
            f"aero_only={COMMANDS[command][1]})")
    return finish(spawn(code), kill_after=kill_after)


CASES = [pytest.param("simulate-rigid", 1, id="simulate-rigid-between-renames")] + [
    pytest.param(c, k, id=f"{c}-{what}", marks=pytest.mark.slow)
    for c in COMMANDS for k, what in ((0, "before-the-swap"), (1, "between-renames"), (None, "at-random"))
    if (c, k) != ("simulate-rigid", 1)]


@pytest.mark.parametrize(("command", "kill_at"), CASES)
def test_a_killed_command_leaves_the_previous_folder_or_the_new_one(tmp_path, monkeypatch, command, kill_at):
    """The previous run and the run after the kill are made in this process, the killed one in
    a child.
    """
    if COMMANDS[command][1]:
        monkeypatch.setattr(suite, "CAPABILITIES", {"aero": aero})
    out = tmp_path / "out"
    argv = _argv(command, tmp_path, out)
    assert main(argv) == 0
    previous = _snapshot(out)

    kill_after = random.Random(command).uniform(0.0, WORK) if kill_at is None else None
    assert _run(command, argv, out, kill_at, kill_after) == -9
    if out.exists():
        if _snapshot(out) != previous:  # the new folder, moved in before the kill
            _complete(command, out)
    else:  # killed between the renames: the previous folder waits beside ...
        (old,) = [p for p in _beside(out) if ".old-" in p.name]
        assert _snapshot(old) == previous
        with pytest.raises(RuntimeError), results_folder(out):  # ... and a write beside, even a
            raise RuntimeError  # failed one, moves it back
        assert _snapshot(out) == previous

    assert main(argv) == 0
    _complete(command, out)
    assert not _beside(out)
