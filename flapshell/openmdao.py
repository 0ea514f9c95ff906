"""flapshell as an OpenMDAO component: thickness in, thrust, power, efficiency, mass and stress out.

:class:`FlapshellComponent` wraps one design evaluation of the coupled flapping wing
(:mod:`flapshell.sensitivity.evaluate`) as an ``ExplicitComponent`` with exact partials from
the discrete adjoint, so that any OpenMDAO driver can optimize the element thicknesses
(docs/openmdao.md; optional extra ``flapshell[openmdao]``).

* ``compute`` runs the forward march of the design (:func:`~flapshell.sensitivity.evaluate.forward_run`)
  and keeps it, keyed by the exact bytes of the thickness vector;
* ``compute_partials`` reuses the kept run of the same design for the adjoint sweep
  (:func:`~flapshell.sensitivity.evaluate.design_gradients`), and makes the run only when no run
  of that design is kept; the partials of a design are kept with its run, so a second request
  for them costs nothing. The sweep runs only when OpenMDAO asks for partials: a driver that
  needs values alone (a line search, a gradient-free driver) pays for forward runs only;
* the mass is linear in the thickness, so its partial is the constant closed form 2 rho A_e,
  declared with its value in ``setup_partials`` (and written again with every partials
  request, since a partials check leaves its own numbers in the subjacobian);
* a failed solve (:data:`~flapshell.sensitivity.SOLVE_FAILURES`) becomes ``om.AnalysisError``
  with the solver's message (``pyOptSparseDriver`` hands it to its optimizer as a failed point,
  ``ScipyOptimizeDriver`` stops and raises it); a bad option or a thickness
  out of :data:`~flapshell.io.THICKNESS_RANGE_M` is a :class:`~flapshell.config.ConfigError`
  naming the parameter and its allowed values, raised before any work.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import openmdao.api as om

from flapshell.config import Config, ConfigError
from flapshell.io import THICKNESS_RANGE_M
from flapshell.mesh import wing_mesh
from flapshell.sensitivity.adjoint import check_gradient_config
from flapshell.sensitivity.evaluate import (
    SOLVE_FAILURES,
    ForwardRun,
    design_gradients,
    forward_run,
    mass_and_gradient,
)

#: the outputs the component can provide, in this order: C_T and C_P (last-cycle averages,
#: paper Eq. 27), eta = C_T / C_P, the mass of both wings (kg) and the KS aggregate of the last
#: cycle's surface von Mises stress (Pa)
OUTPUTS = ("CT", "CP", "eta", "mass", "stress")
#: units of the outputs (OpenMDAO unit strings; None: dimensionless)
UNITS = {"CT": None, "CP": None, "eta": None, "mass": "kg", "stress": "Pa"}
#: allowed range of the adjoint's relative tolerance of the per-step linear solves
ADJOINT_TOL_RANGE = (1e-14, 1e-4)


@dataclass
class _Design:
    """A kept design: its forward run and, once asked for, its partials ({output: (n_el,)})."""

    fwd: ForwardRun
    gradients: dict | None = None
    adjoint_time: float = 0.0


def _check_outputs(name, value) -> None:
    """A ConfigError unless ``value`` is a non-empty sequence of distinct names of ``OUTPUTS``."""
    if isinstance(value, str) or not hasattr(value, "__iter__"):
        raise ConfigError(f"{name} = {value!r} must be a list of names among {OUTPUTS}")
    names = list(value)
    bad = [v for v in names if v not in OUTPUTS]
    if bad or not names or len(set(names)) != len(names):
        raise ConfigError(f"{name} = {value!r} must be distinct names among {OUTPUTS}, at least one")


def _check_adjoint_tol(name, value) -> None:
    """A ConfigError unless ``value`` is a float in ``ADJOINT_TOL_RANGE``."""
    lo, hi = ADJOINT_TOL_RANGE
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= float(value) <= hi:
        raise ConfigError(f"{name} = {value!r} must be a number in [{lo:g}, {hi:g}]")


def _check_stress_scale(name, value) -> None:
    """A ConfigError unless ``value`` is None or a stress scale in [1e5, 1e10] Pa."""
    if value is None:
        return
    if (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
            or not 1e5 <= float(value) <= 1e10):
        raise ConfigError(f"{name} = {value!r} must be None or a stress in [1e5, 1e10] Pa")


def _check_cache_size(name, value) -> None:
    """A ConfigError unless ``value`` is an int >= 1."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{name} = {value!r} must be an integer >= 1 (designs kept with their runs)")


def check_thickness(thickness, n_elements: int, name: str = "thickness") -> np.ndarray:
    """``thickness`` as a float64 (n_elements,) array, or a ConfigError naming ``name``, the shape
    it must have and the allowed range :data:`~flapshell.io.THICKNESS_RANGE_M` (the range a
    thickness file may hold: a value outside it is a unit mistake or a diverged driver, not a
    wing).
    """
    lo, hi = THICKNESS_RANGE_M
    try:
        h = np.array(thickness, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be {n_elements} numbers in [{lo:g}, {hi:g}] m: {exc}") from None
    if h.shape != (n_elements,):
        raise ConfigError(f"{name} has shape {h.shape}; it must have shape ({n_elements},), one value per "
                          f"element, in [{lo:g}, {hi:g}] m")
    out = ~(np.isfinite(h) & (h >= lo) & (h <= hi))
    if np.any(out):
        j = int(np.flatnonzero(out)[0])
        raise ConfigError(f"{name}[{j}] = {float(h[j]):g} m is outside the allowed range [{lo:g}, {hi:g}] m "
                          f"({int(out.sum())} of {n_elements} values are)")
    return h


class FlapshellComponent(om.ExplicitComponent):
    """The coupled flapping wing of one config as a function of its element thicknesses.

    Input ``thickness`` (n_el,) m, by default the uniform ``cfg.material.thickness`` (or the
    option ``initial_thickness``). Outputs, those named in the option ``outputs``: ``CT``,
    ``CP``, ``eta`` (last-cycle averages, paper Eq. 27; dimensionless), ``mass`` (kg, both
    wings) and ``stress`` (Pa, the KS aggregate of the last cycle's surface von Mises stress,
    the value :func:`~flapshell.sensitivity.evaluate` gives for the function "stress"; an
    upper bound of its peak). Partials are dense, of every output with respect to
    ``thickness``: the adjoint's for ``CT``, ``CP``, ``eta`` and ``stress`` (one sweep for all
    of them), the closed form 2 rho A_e for ``mass``.

    Options
    -------
    cfg : :class:`~flapshell.config.Config`, the run (mesh, case, kinematics, solver
        tolerances, force method).
    outputs : the outputs to provide, names of ``OUTPUTS`` (default all five).
    adjoint_tol : relative tolerance of the adjoint's per-step linear solves, in
        ``ADJOINT_TOL_RANGE`` (default 1e-10, :func:`~flapshell.sensitivity.evaluate`'s).
    stress_scale : None or Pa, the scale of the stress aggregate (``evaluate``'s
        ``stress_scale``; a stress constraint should use its limit).
    initial_thickness : None or (n_el,) m, the input's default value.
    warm_start : start each forward run from the trajectory of the last one (nearby designs
        converge in fewer Newton iterations; the values are those of a cold run to the solver
        tolerances, not bit for bit). Default False: every run is cold and reproducible.
    cache_size : how many designs keep their forward runs (default 1, the design evaluated
        last; a run of the paper mesh holds every step's state).

    Attributes
    ----------
    stats : counts and times: ``forward_runs``, ``gradient_sweeps``, ``forward_time`` and
        ``adjoint_time`` (s, summed), ``partials_reused`` (partials requests served from a kept
        run without a forward run).
    """

    def initialize(self):
        """Declare the options (class docstring)."""
        self.options.declare("cfg", default=Config(), types=Config, desc="flapshell run configuration")
        self.options.declare("outputs", default=OUTPUTS, check_valid=_check_outputs,
                             desc=f"outputs to provide, among {OUTPUTS}")
        self.options.declare("adjoint_tol", default=1e-10, check_valid=_check_adjoint_tol,
                             desc="relative tolerance of the adjoint's per-step linear solves")
        self.options.declare("stress_scale", default=None, allow_none=True, check_valid=_check_stress_scale,
                             desc="Pa, scale of the stress aggregate (None: evaluate's default)")
        self.options.declare("initial_thickness", default=None, allow_none=True,
                             desc="(n_el,) m, default value of the input (None: uniform cfg.material.thickness)")
        self.options.declare("warm_start", default=False, types=bool,
                             desc="start each forward run from the last run's trajectory")
        self.options.declare("cache_size", default=1, check_valid=_check_cache_size,
                             desc="designs that keep their forward runs")
        self._cache: OrderedDict[bytes, _Design] = OrderedDict()
        self._warm = None
        self.stats = {"forward_runs": 0, "gradient_sweeps": 0, "forward_time": 0.0, "adjoint_time": 0.0,
                      "partials_reused": 0}

    def setup(self):
        """Check the config against the adjoint's limits, declare the input and outputs."""
        cfg = self.options["cfg"]
        check_gradient_config(cfg)
        self._n_el = wing_mesh(cfg.wing).n_elements
        h0 = self.options["initial_thickness"]
        h0 = (np.full(self._n_el, cfg.material.thickness) if h0 is None
              else check_thickness(h0, self._n_el, "initial_thickness"))
        self._outputs_list = tuple(self.options["outputs"])
        self.add_input("thickness", val=h0, units="m", desc="element thicknesses")
        for name in self._outputs_list:
            self.add_output(name, val=0.0, units=UNITS[name])
        self._cache.clear()
        self._warm = None

    def setup_partials(self):
        """Dense partials of every output; the mass's constant, from the closed form."""
        cfg = self.options["cfg"]
        for name in self._outputs_list:
            if name == "mass":
                g = mass_and_gradient(cfg, np.full(self._n_el, cfg.material.thickness))[1]
                self.declare_partials("mass", "thickness", val=g[None, :])
            else:
                self.declare_partials(name, "thickness")

    def _design(self, thickness) -> _Design:
        """The kept design of ``thickness``, or its forward run, kept (a failed solve: AnalysisError)."""
        h = check_thickness(thickness, self._n_el)
        key = h.tobytes()
        entry = self._cache.get(key)
        if entry is not None:
            self._cache.move_to_end(key)
            return entry
        try:
            fwd = forward_run(self.options["cfg"], h, warm_start=self._warm,
                              stress_scale=self.options["stress_scale"])
        except SOLVE_FAILURES as exc:
            raise om.AnalysisError(f"flapshell forward run failed: {exc}") from exc
        self.stats["forward_runs"] += 1
        self.stats["forward_time"] += fwd.forward_time
        if self.options["warm_start"]:
            self._warm = fwd.run.warm_start()
        entry = self._cache[key] = _Design(fwd)
        while len(self._cache) > self.options["cache_size"]:
            self._cache.popitem(last=False)
        return entry

    def compute(self, inputs, outputs):
        """The values of the design: its forward run (or the kept one of the same thickness)."""
        values = self._design(inputs["thickness"]).fwd.values
        for name in self._outputs_list:
            outputs[name] = values[name]

    def compute_partials(self, inputs, partials):
        """The adjoint partials of the design, over the kept forward run of the same thickness."""
        n_before = self.stats["forward_runs"]
        entry = self._design(inputs["thickness"])
        if self.stats["forward_runs"] == n_before:
            self.stats["partials_reused"] += 1
        if entry.gradients is None:
            functions = tuple(f for f in self._outputs_list if f != "mass")
            try:
                grads, report = design_gradients(entry.fwd, functions, tol=self.options["adjoint_tol"])
            except SOLVE_FAILURES as exc:
                raise om.AnalysisError(f"flapshell adjoint sweep failed: {exc}") from exc
            entry.gradients, entry.adjoint_time = grads, report.wall_time
            self.stats["gradient_sweeps"] += bool(functions)
            self.stats["adjoint_time"] += report.wall_time
        for name, g in entry.gradients.items():
            partials[name, "thickness"] = g[None, :]
        if "mass" in self._outputs_list:
            # set on every call too: a partials check writes its own numbers into the subjacobian
            partials["mass", "thickness"] = entry.fwd.g_mass[None, :]

    def last_forward(self) -> ForwardRun | None:
        """The forward run of the design evaluated last (summary, timings), or None before any."""
        return next(reversed(self._cache.values())).fwd if self._cache else None
