"""flapshell.openmdao.FlapshellComponent and examples/openmdao_optimize.py (coarse case, fast).

* values and partials are those of ``flapshell.sensitivity.evaluate``, bit for bit;
* ``compute_partials`` reuses the forward run that ``compute`` made of the same design, and
  runs it only for a design it does not keep;
* ``check_partials`` and ``check_totals`` (central differences along a random direction, step
  1e-8 m per unit of the direction, forward runs converged to 1e-10): relative error below
  1e-5 (measured: partials 2.3e-8 (CT) to 4.4e-7 (eta), totals 3.4e-10 (CT) to 5.6e-7 (eta);
  the differences' own error, truncation, scales as the step squared: on a two-cycle run
  1.4e-7, 1.2e-5 and 1.2e-3 for C_T at steps 1e-8, 1e-7 and 1e-6, docs/openmdao.md);
* a failed solve is an ``om.AnalysisError`` carrying the solver's message; a bad option or
  thickness is a ConfigError naming the parameter, before any run;
* the example optimizes two SLSQP iterations, records the driver cases, keeps the mass limit.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

om = pytest.importorskip("openmdao.api")

import flapshell.openmdao as fom  # noqa: E402
from flapshell.config import Config, ConfigError, with_overrides  # noqa: E402
from flapshell.openmdao import FlapshellComponent  # noqa: E402
from flapshell.sensitivity import evaluate, mass_and_gradient  # noqa: E402
from flapshell.sensitivity.linearization import AdjointConvergenceError  # noqa: E402
from flapshell.structure.newton import NewtonConvergenceError  # noqa: E402

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "openmdao_optimize.py"
#: central-difference step (m per unit of OpenMDAO's random direction) and the accepted error
STEP, REL_TOL = 1e-8, 1e-5
ALL = ("CT", "CP", "eta", "mass", "stress")


def coarse_config(**over):
    """2 x 4 panels (16 elements), one 20-step cycle, Newton and coupling converged to 1e-10
    (the differences then measure the gradient, not the solvers' residuals).
    """
    return with_overrides(Config(), wing={"n_span": 4, "n_chord": 2}, time={"steps_per_cycle": 20, "n_cycles": 1},
                          solver={"newton_tol": 1e-10, "coupling_tol": 1e-10}, **over)


def coarse_thickness():
    return 5e-4 * (1.0 + 0.2 * np.random.default_rng(0).standard_normal(16))


def make_problem(tmp_path, h=None, **options):
    prob = om.Problem(reports=False, work_dir=str(tmp_path))
    if h is not None:
        prob.model.add_subsystem("design", om.IndepVarComp("thickness", h, units="m"), promotes=["*"])
    comp = prob.model.add_subsystem("wing", FlapshellComponent(**{"cfg": coarse_config(), **options}),
                                    promotes=["*"])
    return prob, comp


class Counter:
    """Wraps ``flapshell.openmdao.forward_run``: counts the forward runs."""

    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return self.fn(*args, **kwargs)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """One problem at a random design: run_model, then the totals; the forward runs counted.
    It keeps 3 designs, so that the checks' differences do not push the design itself out.
    """
    mp = pytest.MonkeyPatch()
    counter = Counter(fom.forward_run)
    mp.setattr(fom, "forward_run", counter)
    prob, comp = make_problem(tmp_path_factory.mktemp("om"), coarse_thickness(), cache_size=3)
    comp.set_check_partial_options(wrt="thickness", method="fd", step=STEP, form="central", directional=True)
    prob.setup(mode="rev")
    prob.run_model()
    after_compute = counter.calls
    totals = prob.compute_totals(of=list(ALL), wrt=["thickness"], return_format="flat_dict")
    after_partials = counter.calls
    sweeps = comp.stats["gradient_sweeps"]
    prob.compute_totals(of=list(ALL), wrt=["thickness"])
    yield {"prob": prob, "comp": comp, "counter": counter, "totals": totals, "after_compute": after_compute,
           "after_partials": after_partials, "sweeps": sweeps, "sweeps_again": comp.stats["gradient_sweeps"]}
    mp.undo()


def test_partials_reuse_the_forward_run_of_compute(solved):
    assert solved["after_compute"] == 1
    assert solved["after_partials"] == 1, "compute_partials ran the forward again"
    assert solved["sweeps"] == 1
    assert solved["sweeps_again"] == 1, "a second request for the same design's partials swept again"
    assert solved["comp"].stats["partials_reused"] >= 1


def test_values_and_partials_are_evaluate_s_bit_for_bit(solved):
    prob, totals = solved["prob"], solved["totals"]
    ev = evaluate(coarse_config(), coarse_thickness(), functions=ALL)
    for name in ALL:
        assert prob.get_val(name)[0] == ev.values[name], name
        assert np.array_equal(totals[name, "thickness"].ravel(), ev.gradients[name]), name


def test_check_partials_directional_central_difference(solved):
    data = solved["prob"].check_partials(method="fd", out_stream=None)["wing"]
    errors = {of: data[of, "thickness"]["rel error"].forward for of in ALL}
    print("check_partials relative errors:", errors)
    assert max(errors.values()) < REL_TOL, errors


def test_check_totals_directional_central_difference(solved):
    data = solved["prob"].check_totals(of=list(ALL), wrt=["thickness"], method="fd", step=STEP, form="central",
                                       directional=True, out_stream=None)
    errors = {of: v["rel error"].reverse for (of, _), v in data.items()}
    print("check_totals relative errors:", errors)
    assert set(errors) == set(ALL)
    assert max(errors.values()) < REL_TOL, errors


def test_partials_of_a_design_not_kept_run_it_first(tmp_path, monkeypatch, solved):
    """``compute_partials`` at a design ``compute`` has not seen makes its forward run (once) and
    gives the partials and values of a run of that design (the solved fixture's, bit for bit).
    """
    counter = Counter(fom.forward_run)
    monkeypatch.setattr(fom, "forward_run", counter)
    prob, comp = make_problem(tmp_path, outputs=("CT", "mass"))
    prob.setup()
    h = coarse_thickness()
    partials = {}
    comp.compute_partials({"thickness": h}, partials)
    assert counter.calls == 1
    outputs = {}
    comp.compute({"thickness": h.copy()}, outputs)
    assert counter.calls == 1
    assert outputs["CT"] == solved["prob"].get_val("CT")[0]
    assert np.array_equal(partials["CT", "thickness"], solved["totals"]["CT", "thickness"])
    assert np.array_equal(partials["mass", "thickness"].ravel(), mass_and_gradient(coarse_config(), h)[1])


def test_failed_solves_are_analysis_errors(tmp_path, monkeypatch):
    def newton_fails(*args, **kwargs):
        raise NewtonConvergenceError(7, 20, [1e-2, 3e-3])

    monkeypatch.setattr(fom, "forward_run", newton_fails)
    prob, _ = make_problem(tmp_path)
    prob.setup()
    with pytest.raises(om.AnalysisError, match=r"Newton did not converge at time step 7 after 20 iterations"):
        prob.run_model()

    def adjoint_fails(*args, **kwargs):
        raise AdjointConvergenceError(12, 3e-9, 40, 1e-10)

    monkeypatch.undo()
    monkeypatch.setattr(fom, "design_gradients", adjoint_fails)
    prob, _ = make_problem(tmp_path, outputs=("CT",))
    prob.setup()
    prob.run_model()
    with pytest.raises(om.AnalysisError, match=r"linear solve of step 12 did not converge"):
        prob.compute_totals(of=["CT"], wrt=["thickness"])


def test_bad_options_and_thickness_are_named_before_any_run(tmp_path, monkeypatch):
    counter = Counter(fom.forward_run)
    monkeypatch.setattr(fom, "forward_run", counter)
    with pytest.raises(ConfigError, match=r"outputs = .*'lift'.* among \('CT', 'CP', 'eta', 'mass', 'stress'\)"):
        FlapshellComponent(outputs=("CT", "lift"))
    with pytest.raises(ConfigError, match=r"adjoint_tol = 0.1 must be a number in \[1e-14, 0.0001\]"):
        FlapshellComponent(adjoint_tol=0.1)
    with pytest.raises(ConfigError, match=r"stress_scale = -1.0 must be None or a stress in \[1e5, 1e10\] Pa"):
        FlapshellComponent(stress_scale=-1.0)
    with pytest.raises(ConfigError, match="cache_size"):
        FlapshellComponent(cache_size=0)
    prob, _ = make_problem(tmp_path, initial_thickness=np.full(15, 5e-4))
    with pytest.raises(ConfigError, match=r"initial_thickness has shape \(15,\); it must have shape \(16,\)"):
        prob.setup()
    prob, _ = make_problem(tmp_path)
    prob.setup()
    h = np.full(16, 5e-4)
    h[3] = -1e-4
    prob.set_val("thickness", h)
    with pytest.raises(ConfigError, match=r"thickness\[3\] = -0.0001 m is outside the allowed range \[1e-06, 0.05\] m"):
        prob.run_model()
    assert counter.calls == 0


def test_example_optimizes_and_records(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("openmdao_optimize", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    out = tmp_path / "opt"
    res = example.main(["--out", str(out), "--max-iter", "2", "--n-span", "4", "--n-chord", "2",
                        "--steps-per-cycle", "20", "--cycles", "1"])
    printed = capsys.readouterr().out
    assert "start: CT =" in printed and "final: CT =" in printed
    cases_file = out / example.CASES_FILE
    assert cases_file.is_file() and res["cases"] == cases_file
    cases = om.CaseReader(str(cases_file)).get_cases("driver")
    assert len(cases) >= 2
    assert res["stats"]["forward_runs"] <= len(cases)
    assert res["stats"]["gradient_sweeps"] <= res["stats"]["forward_runs"]
    last = cases[-1]
    assert last.get_objectives(scaled=False)["CT"][0] == res["final"]["CT"]
    assert last.get_constraints(scaled=False)["mass"][0] == res["final"]["mass"]
    assert res["final"]["mass"] <= res["mass0"] * (1.0 + 1e-9)
    assert res["final"]["CT"] > res["start"]["CT"]
    h = res["thickness"]
    assert np.all(h >= 0.3e-3 * (1 - 1e-12)) and np.all(h <= 2e-3 * (1 + 1e-12))
