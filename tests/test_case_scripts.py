"""The study scripts of cases/ check their input before any work, like the commands."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _main(name):
    spec = importlib.util.spec_from_file_location(f"cases_{name}", ROOT / "cases" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_shedding_fraction_without_step_fraction_is_exit_2_and_writes_nothing(tmp_path, capsys):
    for name in ("baseline", "stress_study"):
        out = tmp_path / name
        assert _main(name)(["--shedding", "quarter-panel", "--shedding-fraction", "0.2", "--out", str(out)]) == 2
        assert "--shedding step-fraction" in capsys.readouterr().err and not out.exists()


def test_baseline_refuses_a_folder_of_another_configuration(tmp_path, capsys):
    """A stored baseline of other settings (here: none recorded) is not read as this one's."""
    case1 = tmp_path / "b" / "case1"
    case1.mkdir(parents=True)
    (case1 / "summary.json").write_text(json.dumps({"config": {"case": 1}, "CT_ave": 1.0}))
    assert _main("baseline")(["--out", str(tmp_path / "b")]) == 2
    assert "another configuration" in capsys.readouterr().err
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["case1"]
