"""The paper's two thickness-optimization problems, scaled for MMA, and one optimization run.

Stanford & Beran (2013), "Optimal thickness distributions of aeroelastic flapping shells",
section 6:

* Eq. (28), ``"max-thrust"``: maximize ``CT_ave`` s.t. ``mass <= mass0`` and the element-wise
  bounds of Table 2 (``x_min`` = 0.3, 0.3, 0.15, 0.35 mm for cases 1-4, ``x_max`` = 2 mm);
* Eq. (29), ``"min-power"``: minimize ``CP_ave`` s.t. ``mass <= mass0``, ``CT_ave >= CT0`` and
  the bounds of Table 3 (0.15 mm to 2 mm);
* ``"max-efficiency"`` (section 6 names it, and does not solve it): maximize
  ``eta = CT_ave / CP_ave`` s.t. ``mass <= mass0``, ``CT_ave >= CT0`` and Table 3's bounds (the
  constraints of Eq. 29, so that a more efficient wing does not buy its efficiency by giving
  up thrust).

``mass0`` is the mass of the uniform design ``cfg.material.thickness`` (0.5 mm; both wings, in
closed form from the element areas) and ``CT0``/``CP0`` are flapshell's own last-cycle
averages of that uniform design (a forward run; not the paper's numbers).

Scaling (what MMA sees)
-----------------------
* design variable ``x_j`` = thickness of element ``j`` in **mm** (so the bounds are the
  tables' numbers and every span ``x_max - x_min`` is 1.65-1.85: MMA's move limit and
  asymptote fractions act on O(1) numbers);
* objective ``f0 = -CT_ave / CT0`` (Eq. 28), ``f0 = CP_ave / CP0`` (Eq. 29) or
  ``f0 = -eta / eta0`` (max-efficiency, ``eta0 = CT0 / CP0``): -1 or +1 at the baseline;
* constraints ``g_1 = mass / mass0 - 1 <= 0`` and (Eq. 29, max-efficiency)
  ``g_2 = 1 - CT_ave / CT0 <= 0``:
  fractions of the limit, so ``feas_tol = 1e-4`` means 0.01 % of ``mass0`` or ``CT0``;
  with a stress limit (:func:`with_stress_limit`, not in the paper) also
  ``g_stress = KS / limit - 1 <= 0``, KS the aggregate of the surface von Mises stress over
  the last cycle (:mod:`flapshell.sensitivity.stress`, an upper bound of its peak), last;
* gradients by the chain rule, ``d/dx_j = 1e-3 d/dt_j`` (``t_j`` in m); eta's by the quotient
  rule from those of C_T and C_P.

MMA's own scaling is therefore off (``MMASettings.scaling = "none"``); see
:func:`paper_run_settings` for the settings used.

:func:`paper_run_settings` gives the driver settings of the paper runs;
:func:`flapshell.optimize.case.optimize_case` runs one of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flapshell.config import CASES, Config
from flapshell.mesh import wing_mesh
from flapshell.optimize.mma import MMASettings
from flapshell.optimize.settings import RunSettings
from flapshell.sensitivity.stress import WINDOWS

#: Matrix-cracking stress of carbon-fibre plain weave quoted in section 6 of the paper (Pa).
STRESS_LIMIT_PA = 80e6
#: A constraint is at its limit when its scaled value ``|g_i|`` is at most this (0.5 % of
#: ``mass0`` or ``CT0``), and active when it is also binding (:func:`constraint_activity`).
#: The paper's Table 2 masses sit 0.04-0.27 % below ``mass0`` and its Table 3 thrusts
#: 0.02-0.05 % above ``CT0`` (case 3, reported inactive: 0.93 %).
ACTIVE_TOL = 5e-3


def constraint_activity(scaled_value: float, multiplier: float, kkt_tol: float) -> tuple[bool, bool]:
    """``(at_limit, active)`` of one constraint of an optimum.

    ``at_limit``: the scaled value is within :data:`ACTIVE_TOL` of zero (the only test the
    paper's tables allow, since they give values and no multipliers). ``active``: at the limit
    *and* binding, i.e. its multiplier exceeds ``kkt_tol``, the stopping rule's KKT tolerance; a
    smaller multiplier cannot be told from zero at the accuracy to which the optimum satisfies
    its KKT conditions, so such a constraint only happens to lie near its limit. A NaN multiplier
    (no subproblem solved yet) leaves the value test alone.

    Parameters
    ----------
    scaled_value : float
        ``g_i`` at the optimum (``<= 0`` feasible).
    multiplier : float
        Its Lagrange multiplier from the subproblem whose solution is the optimum; may be NaN.
    kkt_tol : float
        The KKT tolerance of the run, >= 0.
    """
    at_limit = abs(float(scaled_value)) <= ACTIVE_TOL
    lam = float(multiplier)
    return at_limit, bool(at_limit and (math.isnan(lam) or lam > kkt_tol))


def describe_active(summary: dict) -> str:
    """The active constraints of an optimization summary in words, e.g. ``"thrust"``, with any
    constraint at its limit that does not bind named after them:
    ``"thrust; mass at its limit, not binding (multiplier 4.0e-07)"``.
    """
    cons = summary.get("constraints", [])
    text = ", ".join(c["name"] for c in cons if c["active"]) or "none"
    loose = [f"{c['name']} at its limit, not binding (multiplier {c['multiplier']:.1e})"
             for c in cons if c.get("at_limit", c["active"]) and not c["active"]]
    return "; ".join([text] + loose)


# ----------------------------------------------------------------------------------------
# The problems and the paper's tables
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Problem:
    """One of the paper's optimization problems.

    name : ``"max-thrust"`` (Eq. 28), ``"min-power"`` (Eq. 29) or ``"max-efficiency"``.
    equation : the paper's equation number, or "-" for a problem the paper does not solve.
    objective : ``"CT"``, ``"CP"`` or ``"eta"`` (last-cycle averages, paper Eq. 27).
    maximize : True for Eq. (28) and max-efficiency.
    constraints : ``("mass",)`` or ``("mass", "thrust")``, in the order of MMA's ``f_i``, and
        ``"stress"`` last with a stress limit.
    stress_limit_Pa : None, or the limit of the stress aggregate (:func:`with_stress_limit`).
    stress_window : the steps the aggregate covers, "last-cycle" (the periodic response) or
        "run" (the start-up from rest included).
    """

    name: str
    equation: str
    objective: str
    maximize: bool
    constraints: tuple[str, ...]
    description: str
    stress_limit_Pa: float | None = None
    stress_window: str = "last-cycle"

    def bounds_mm(self, case: int) -> tuple[float, float]:
        """``(x_min, x_max)`` in mm for ``case`` (paper Table 2 or 3; max-efficiency: Table 3's,
        :data:`EFFICIENCY_BOUNDS_MM`).
        """
        if self.name not in PAPER_PROBLEMS:
            check_case(case)
            return EFFICIENCY_BOUNDS_MM
        row = paper_row(self.name, case)
        return row.xmin_mm, row.xmax_mm

    @property
    def functions(self) -> tuple[str, ...]:
        """Functions whose gradients the evaluator must return (mass is closed form here; eta's
        gradient is formed from C_T's and C_P's).
        """
        base = ("CT",) if self.name == "max-thrust" else ("CT", "CP")
        return base + (("stress",) if self.stress_limit_Pa is not None else ())

    @property
    def source(self) -> str:
        """Where the problem comes from: ``"Eq. (28)"``, or ``"not in the paper"``."""
        return "not in the paper" if self.equation == "-" else f"Eq. {self.equation}"

    @property
    def label(self) -> str:
        """The problem's name, with its stress limit: ``"max-thrust, stress <= 80 MPa"``."""
        if self.stress_limit_Pa is None:
            return self.name
        over = "" if self.stress_window == "last-cycle" else " over the whole run"
        return f"{self.name}, stress <= {self.stress_limit_Pa / 1e6:g} MPa{over}"


PROBLEMS = {
    "max-thrust": Problem("max-thrust", "(28)", "CT", True, ("mass",),
                          "maximize CT_ave s.t. mass <= mass0, x_min <= x <= x_max"),
    "min-power": Problem("min-power", "(29)", "CP", False, ("mass", "thrust"),
                         "minimize CP_ave s.t. mass <= mass0, CT_ave >= CT0, x_min <= x <= x_max"),
    "max-efficiency": Problem("max-efficiency", "-", "eta", True, ("mass", "thrust"),
                              "maximize eta = CT_ave / CP_ave s.t. mass <= mass0, CT_ave >= CT0, "
                              "x_min <= x <= x_max (not solved in the paper)"),
}
#: the paper's two problems, those of ``reproduce`` and of its Tables 2 and 3
PAPER_PROBLEMS = ("max-thrust", "min-power")
#: ``(x_min, x_max)`` in mm of the max-efficiency problem: Table 3's, the bounds of the power
#: problem whose constraints it shares
EFFICIENCY_BOUNDS_MM = (0.15, 2.0)


def get_problem(name: str | Problem) -> Problem:
    """The :class:`Problem` called ``name``; a ValueError names the allowed values."""
    if isinstance(name, Problem):
        return name
    if name not in PROBLEMS:
        raise ValueError(f"problem = {name!r} is not one of {tuple(PROBLEMS)}")
    return PROBLEMS[name]


def with_stress_limit(problem: str | Problem, limit_pa: float | None, window: str = "last-cycle") -> Problem:
    """``problem`` with the constraint ``KS / limit_pa - 1 <= 0`` on the aggregate of the surface
    von Mises stress over ``window`` (:data:`~flapshell.sensitivity.stress.WINDOWS`: the last
    cycle, or the whole run with its start-up from rest) (``limit_pa`` None: the problem as
    it is). The aggregate bounds the peak from above, so a design that meets it meets the limit.
    """
    p = get_problem(problem)
    if window not in WINDOWS:
        raise ValueError(f"stress window = {window!r} is not one of {WINDOWS}")
    if limit_pa is None:
        return p
    v = float(limit_pa)
    if not (math.isfinite(v) and 1e5 <= v <= 1e10):
        raise ValueError(f"stress limit = {limit_pa!r} Pa must lie in [1e5, 1e10]")
    base = get_problem(p.name)
    over = "last cycle" if window == "last-cycle" else "whole run"
    return Problem(base.name, base.equation, base.objective, base.maximize, base.constraints + ("stress",),
                   f"{base.description}, KS(von Mises, {over}) <= {v / 1e6:g} MPa", v, window)


def check_case(case) -> int:
    """``case`` as an int, or a ValueError naming the allowed boundary-condition cases."""
    if isinstance(case, bool) or not isinstance(case, (int, np.integer)) or int(case) not in CASES:
        raise ValueError(f"case = {case!r} is not one of the boundary-condition cases {CASES}")
    return int(case)


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's Table 2 or 3 (both wings; mass in g)."""

    xmin_mm: float
    xmax_mm: float
    mass0_g: float
    CT0: float
    CP0: float
    mass_g: float
    CT: float
    CP: float


#: Table 2 of Stanford & Beran (2013): peak-thrust designs, Eq. (28).
PAPER_TABLE_2 = {
    1: PaperRow(0.3, 2.0, 7.0, 0.3894, 0.8813, 6.997, 0.4568, 1.0749),
    2: PaperRow(0.3, 2.0, 7.0, 0.4008, 0.9060, 6.981, 0.5237, 1.2463),
    3: PaperRow(0.15, 2.0, 7.0, 0.3782, 0.8519, 6.992, 0.3884, 0.8947),
    4: PaperRow(0.35, 2.0, 7.0, 0.3860, 0.8701, 6.981, 0.4071, 0.9233),
}
#: Table 3 of Stanford & Beran (2013): minimum-power designs, Eq. (29).
PAPER_TABLE_3 = {
    1: PaperRow(0.15, 2.0, 7.0, 0.3894, 0.8813, 4.5611, 0.3896, 0.8531),
    2: PaperRow(0.15, 2.0, 7.0, 0.4008, 0.9060, 3.6321, 0.4009, 0.8533),
    3: PaperRow(0.15, 2.0, 7.0, 0.3782, 0.8519, 2.1077, 0.3817, 0.8396),
    4: PaperRow(0.15, 2.0, 7.0, 0.3860, 0.8701, 3.4785, 0.3861, 0.8467),
}


def paper_row(problem: str | Problem, case: int) -> PaperRow:
    """The paper's table row of ``problem`` (Table 2 or 3) and ``case``; a ValueError for a
    problem the paper does not solve.
    """
    p = get_problem(problem)
    case = check_case(case)
    if p.name not in PAPER_PROBLEMS:
        raise ValueError(f"problem {p.name!r} has no table in the paper (its problems: {PAPER_PROBLEMS})")
    return (PAPER_TABLE_2 if p.name == "max-thrust" else PAPER_TABLE_3)[case]



# ----------------------------------------------------------------------------------------
# Mass (closed form) and the driver settings
# ----------------------------------------------------------------------------------------


def element_mass_gradient(cfg: Config) -> np.ndarray:
    """``d mass / d t_j`` (n_el,) in kg/m: ``2 rho A_j`` (both wings, areas of the mesh)."""
    return 2.0 * cfg.material.density * wing_mesh(cfg.wing).element_areas()


def uniform_mass(cfg: Config) -> float:
    """Mass (kg, both wings) of the uniform design ``cfg.material.thickness``: ``mass0``."""
    return float(np.sum(element_mass_gradient(cfg)) * cfg.material.thickness)


def paper_run_settings(max_iter: int = 50, **mma_overrides) -> RunSettings:
    """Driver settings used for the paper problems (scaled as in the module docstring).

    ``move = 0.2`` (at most 0.33-0.37 mm per iteration, which keeps the nonlinear solves of the
    next design close to converged ones), ``kkt_tol = 1e-5``, ``f_tol = 1e-5`` with ``x_tol =
    1e-3`` (0.002 mm), ``feas_tol = 1e-4``; ``asymin = 1e-3`` (Svanberg's default is 0.01): the
    asymptotes may come within 0.1 % of a variable's span of it, so that MMA's approximation of
    an oscillating variable can become as curved as it needs (at 0.01, thin root elements of
    case 3's thrust run cycled with period 2). ``move_adapt = True`` with ``move_adapt_tol =
    1e-4``: an objective worse than the last one's by more than 1e-4 of its magnitude, at two
    feasible iterates, halves the move limit for that step (it regrows by 2 after each
    first-try iteration that is not worse). The threshold lies between the early oscillation
    of full steps (1e-2 to 3e-2 of the objective) and the wobble of the power runs' objectives
    near their optima (1e-5 to 2e-5, the noise of C_P at solver tolerance 1e-8); the measured
    runs behind these choices are in docs/optimize.md, "Driver settings of the paper runs".
    ``mma_overrides`` replace any :class:`~flapshell.optimize.mma.MMASettings` field.
    """
    mma = MMASettings(**{"move": 0.2, "kkt_tol": 1e-5, "f_tol": 1e-5, "x_tol": 1e-3,
                         "feas_tol": 1e-4, "asymin": 1e-3, **mma_overrides})
    return RunSettings(mma=mma, max_iter=max_iter, move_adapt=True, move_adapt_tol=1e-4)
