"""Command line: simulate --rigid writes the results folder; bad input is a clear error; the
README's synopsis is the parser's.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import meshio
import pytest

from flapshell.cli import main, make_parser
from flapshell.verification import aero, suite


def test_python_m_flapshell_is_the_command():
    """``python -m flapshell`` runs the same parser and exit statuses as the console script."""
    ok = subprocess.run([sys.executable, "-m", "flapshell", "simulate", "--help"], capture_output=True, text=True,
                        timeout=300)
    assert ok.returncode == 0 and ok.stdout.startswith("usage: flapshell simulate")
    bad = subprocess.run([sys.executable, "-m", "flapshell", "simulate", "--case", "7"], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and "--case" in bad.stderr


def test_simulate_rigid_cli(tmp_path, capsys):
    """The flags reach the run beside the --config file's keys of the same section (aero)."""
    out = tmp_path / "r"
    cfg = tmp_path / "c.toml"
    cfg.write_text("[wing]\nn_span = 4\nn_chord = 2\n[aero]\nshedding = \"step-fraction\"\n")
    rc = main(["simulate", "--rigid", "--config", str(cfg), "--cycles", "1", "--steps-per-cycle", "12",
               "--force-method", "kutta-joukowski", "--induced-drag", "free-vorticity", "--out", str(out),
               "--quiet"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["n_steps"] == 12 and s["force_method"] == "kutta-joukowski"
    assert s["config"]["wing"]["n_span"] == 4
    aero_cfg = s["config"]["aero"]
    assert aero_cfg["induced_drag"] == "free-vorticity" and aero_cfg["shedding"] == "step-fraction"
    assert "CT_ave" in capsys.readouterr().out
    # without the flag the run keeps its configuration's induced drag (the paper's by default)
    assert getattr(make_parser().parse_args(["simulate", "--rigid"]), "induced_drag", None) is None


def test_shedding_flags_reach_the_config_and_check_their_use(tmp_path, capsys):
    """--shedding and --shedding-fraction set aero.shedding and aero.shedding_fraction; the
    fraction outside (0, 1], or without the step-fraction shedding, is a clear error before any
    work.
    """
    from flapshell.cli.options import build_config

    p = make_parser()
    cfg = build_config(p.parse_args(["simulate", "--shedding", "step-fraction", "--shedding-fraction", "0.25"]))
    assert cfg.aero.shedding == "step-fraction" and cfg.aero.shedding_fraction == 0.25
    assert build_config(p.parse_args(["simulate", "--shedding", "quarter-panel"])).aero.shedding == "quarter-panel"
    g = build_config(p.parse_args(["gradient", "--case", "1", "--force-method", "kutta-joukowski", "--shedding",
                                   "step-fraction", "--shedding-fraction", "0.4"])).aero
    assert (g.force_method, g.shedding, g.shedding_fraction) == ("kutta-joukowski", "step-fraction", 0.4)
    toml = tmp_path / "c.toml"
    toml.write_text("[aero]\nshedding = \"step-fraction\"\n")
    assert build_config(p.parse_args(["sweep", "--set", "aero.core_radius=1e-6", "--config", str(toml),
                                      "--shedding-fraction", "0.5"])).aero.shedding_fraction == 0.5
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--rigid", "--shedding-fraction", "1.5"])
    assert e.value.code == 2
    assert "--shedding-fraction must lie in (0, 1], got 1.5" in capsys.readouterr().err
    out = tmp_path / "never"
    rc = main(["simulate", "--rigid", "--shedding", "quarter-panel", "--shedding-fraction", "0.2", "--out", str(out),
               "--quiet"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "--shedding-fraction" in err and "--shedding step-fraction" in err
    assert not out.exists()
    toml.write_text("[aero]\nshedding = \"quarter-panel\"\n")  # the configuration's shedding counts too
    rc = main(["gradient", "--case", "1", "--config", str(toml), "--shedding-fraction", "0.2", "--out", str(out),
               "--quiet"])
    assert rc == 2 and "--shedding step-fraction" in capsys.readouterr().err
    assert not out.exists()



@pytest.mark.parametrize("text, needle", [
    ("[wing]\nchord = -1.0\n", "wing.chord"),
    ("[wing]\nspan = 1.0\n", "span"),
    ("case = 7\n", "case"),
])
def test_bad_config_is_a_clear_error_and_writes_nothing(tmp_path, capsys, text, needle):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "never"
    rc = main(["simulate", "--rigid", "--config", str(cfg), "--out", str(out), "--quiet"])
    assert rc == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".never")]


def test_bad_flag_values_are_rejected(capsys):
    with pytest.raises(SystemExit) as e:
        main(["simulate", "--rigid", "--cycles", "0"])
    assert e.value.code == 2
    assert "--cycles must be >= 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["simulate", "--rigid", "--case", "9"])


def test_thickness_file_errors_before_any_work(tmp_path, capsys):
    """A wrong length or an unphysical value is a clear error naming the file and the range."""
    short = tmp_path / "short.csv"
    short.write_text("\n".join(["0.0005"] * 10))
    rc = main(["simulate", "--thickness", str(short), "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2 and "256 elements" in capsys.readouterr().err
    neg = tmp_path / "neg.csv"
    neg.write_text("\n".join(["0.0005"] * 255 + ["-0.001"]))
    rc = main(["simulate", "--thickness", str(neg), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "element 255" in err and "range" in err
    assert not (tmp_path / "o").exists()


def test_simulate_flexible_cli_tiny_mesh(tmp_path):
    """The default (flexible) run writes the coupled results folder."""
    cfg = tmp_path / "c.toml"
    cfg.write_text("[wing]\nn_span = 4\nn_chord = 2\n[time]\nsteps_per_cycle = 20\nn_cycles = 1\n")
    out = tmp_path / "f"
    assert main(["simulate", "--config", str(cfg), "--out", str(out), "--quiet", "--vtk"]) == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("CT_ave", "CP_ave", "CL_ave", "eta", "mass_kg", "max_von_mises_Pa", "tip_w_max_m"):
        assert key in s
    assert s["mass_kg"] == pytest.approx(2 * 1400 * 0.5e-3 * 0.05 * 0.10)
    # One cycle: the last-cycle peak spans every step but the undeformed start, so it is the
    # whole run's peak.
    assert s["max_von_mises_last_cycle_Pa"] == s["max_von_mises_Pa"] > 0
    assert s["max_von_mises_last_cycle_t_over_T"] == s["max_von_mises_t_over_T"]
    for name in ("history.csv", "force_history.png", "tip_history.png", "power_parts.png", "wing_wake.png"):
        assert (out / name).is_file()
    wing = meshio.read(out / "vtk" / "wing_0019.vtu")
    assert wing.cells_dict["triangle"].shape == (16, 3)
    assert "pressure_jump_Pa" in wing.cell_data and "thickness_m" in wing.cell_data
    wake = meshio.read(out / "vtk" / "wake_0019.vtu")
    assert wake.cell_data["circulation_m2_s"][0].shape == (19 * 4,)  # step 20 sees 19 shed rows
    assert (out / "vtk" / "series_wing.pvd").read_text().count("<DataSet") == 20


def test_verify_command_writes_records(tmp_path, monkeypatch, capsys):
    """`flapshell verify` writes verification.json with the documented fields (aero cases only
    here, to keep the test fast) and exits 0 when every case passes.
    """
    monkeypatch.setattr(suite, "CAPABILITIES", {"aero": aero})
    out = tmp_path / "v"
    rc = main(["verify", "--quick", "--out", str(out), "--quiet"])
    recs = json.loads((out / "verification.json").read_text())
    assert rc == 0 and len(recs) >= 10
    assert set(recs[0]) == {"name", "quantity", "reference", "computed", "rel_error", "tolerance", "passed", "source"}
    assert "passed, 0 failed" in capsys.readouterr().out


def test_function_flag_takes_several_names_and_repeats(capsys):
    """``--function CT CP`` and ``--function CT --function CP`` name the same functions; an
    unknown name is an error naming the allowed ones.
    """
    p = make_parser()
    assert p.parse_args(["gradient", "--function", "CT", "CP"]).function == ["CT", "CP"]
    assert p.parse_args(["gradient", "--function", "CT", "--function", "CP", "eta"]).function == [
        "CT", "CP", "eta"]
    with pytest.raises(SystemExit):
        p.parse_args(["gradient", "--function", "CX"])
    assert "invalid choice: 'CX'" in capsys.readouterr().err


def _readme_synopsis() -> dict[str, str]:
    """The README's command-line synopsis: command -> its text (continuation lines joined)."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = text.split("## Command line", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    commands: dict[str, str] = {}
    for line in block.strip().splitlines():
        if line.startswith("flapshell "):
            name = line.split()[1]
            commands[name] = line
        else:
            commands[name] += " " + line.strip()
    return commands


def test_readme_synopsis_matches_the_parser():
    """Every subcommand of the parser is in the README's synopsis with exactly its flags, in
    the parser's usage form (choices and metavars included).
    """
    parser = make_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    readme = _readme_synopsis()
    assert sorted(readme) == sorted(sub.choices)
    for name, p in sub.choices.items():
        usage = " ".join(p.format_usage().split())
        usage = usage.removeprefix(f"usage: flapshell {name} ").replace("[-h] ", "")
        assert " ".join(readme[name].split()) == f"flapshell {name} {usage}", name
