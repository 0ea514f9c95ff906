"""A cheap analytic stand-in for the aeroelastic solver and its adjoint, with known optima.

With ``x_j`` the thickness of element ``j`` in mm and ``w_j = A_j / sum(A)`` the area fractions:

    CT(x) = c0 + sum_j w_j (b_j x_j - k x_j^2 / 2),   b_j = k tau_j (concave, separable)
    CP(x) = p0 + e sum_j w_j x_j                       (linear: thin wings need less power)
    mass(x) = 2 rho sum_j A_j x_j 1e-3                 (the real closed form)

``tau_j`` (the unconstrained thrust maximiser) grows from 0.1 mm at the root to 2.6 mm at the
tip (along the chord instead for case 3, as the paper's Fig. 7), so:

* max-thrust (Eq. 28): ``x_j = clip(tau_j - lam / k)`` with the mass constraint active (the
  unconstrained optimum is heavier than the uniform 0.5 mm wing); ``lam`` by bisection;
* min-power (Eq. 29): ``x_j = clip(tau_j - e / (mu k))`` with the thrust constraint active and
  the mass constraint inactive; ``mu`` by bisection on ``CT(x) = CT0``.

``c0`` is set so that ``CT(0.5 mm) = 0.33``; gradients are exact (per metre of thickness).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from flapshell.config import Config
from flapshell.coupling import WarmStart
from flapshell.io import results_folder, write_history, write_summary
from flapshell.mesh import wing_mesh
from flapshell.structure.newton import NewtonConvergenceError

K = 0.2
E = 0.05
CT_BASE = 0.33
P0 = 0.75


class Interrupted(BaseException):
    """Stands in for KeyboardInterrupt / a killed job."""


@dataclass
class FakeEvaluation:
    values: dict
    gradients: dict
    summary: dict
    forward_time: float = 0.0
    adjoint_time: float = 0.0
    warm_start: WarmStart | None = None


def _data(cfg: Config):
    mesh = wing_mesh(cfg.wing)
    A = mesh.element_areas()
    w = A / A.sum()
    c = mesh.element_centroids()
    s = c[:, 0] / cfg.wing.chord if cfg.case == 3 else c[:, 1] / cfg.wing.length
    tau = 0.1 + 2.5 * s**2
    return w, tau, A


def ct_cp(cfg: Config, x_mm: np.ndarray):
    """CT, CP and their gradients per mm."""
    w, tau, _ = _data(cfg)
    b = K * tau
    q = np.sum(w * (b * 0.5 - 0.5 * K * 0.25))
    ct = CT_BASE - q + np.sum(w * (b * x_mm - 0.5 * K * x_mm**2))
    cp = P0 + E * np.sum(w * x_mm)
    return float(ct), float(cp), w * (b - K * x_mm), E * w


def mass_kg(cfg: Config, x_mm: np.ndarray) -> float:
    _, _, A = _data(cfg)
    return float(2.0 * cfg.material.density * np.sum(A * x_mm) * 1e-3)


def von_mises(x_mm: np.ndarray) -> float:
    return float(20e6 * 0.5 / np.min(x_mm))


def stress(cfg: Config, x_mm: np.ndarray):
    """A smooth stand-in for the stress aggregate (Pa), 20e6 sum_j w_j (0.5 / x_j)^2 (20 MPa at
    the uniform 0.5 mm wing, higher where the wing is thinned), and its gradient per mm.
    """
    w, _, _ = _data(cfg)
    r = 0.5 / x_mm
    return float(20e6 * np.sum(w * r**2)), -2.0 * 20e6 * w * r**2 / x_mm


@dataclass
class FakePhysics:
    """``evaluate`` and ``forward`` callables of the fake physics; failures can be injected.

    fail_calls : 1-based evaluation numbers that raise NewtonConvergenceError.
    nan_calls : evaluation numbers that return a NaN thrust.
    interrupt_call : evaluation number that raises :class:`Interrupted`.
    """

    fail_calls: set = field(default_factory=set)
    nan_calls: set = field(default_factory=set)
    interrupt_call: int | None = None
    calls: int = 0
    forward_calls: int = 0
    requested: list = field(default_factory=list)
    tolerances: list = field(default_factory=list)  # (newton_tol, coupling_tol) per evaluation
    forward_tolerances: list = field(default_factory=list)
    stress_scales: list = field(default_factory=list)  # the stress_scale of each evaluation
    stress_windows: list = field(default_factory=list)  # and its stress_window

    def evaluate(self, cfg, thickness, *, case=None, functions=("CT", "CP", "eta", "mass"),
                 progress=None, stress_scale=None, stress_window=None):

        self.calls += 1
        self.requested.append(tuple(functions))
        self.stress_scales.append(stress_scale)
        self.stress_windows.append(stress_window)
        self.tolerances.append((cfg.solver.newton_tol, cfg.solver.coupling_tol))
        if self.calls == self.interrupt_call:
            raise Interrupted()
        if self.calls in self.fail_calls:
            raise NewtonConvergenceError(17, 25, [1.0, 3.0, 9.0])
        x = np.asarray(thickness) * 1e3
        ct, cp, dct, dcp = ct_cp(cfg, x)
        if self.calls in self.nan_calls:
            ct = math.nan
        m = mass_kg(cfg, x)
        ks, dks = stress(cfg, x)
        values = {"CT": ct, "CP": cp, "eta": ct / cp, "CL": 0.0, "mass": m, "stress": ks}
        grads = {"CT": dct * 1e3, "CP": dcp * 1e3, "eta": (dct * cp - ct * dcp) / cp**2 * 1e3,
                 "mass": np.full(x.size, m / x.sum() * 1e3), "stress": dks * 1e3}
        summary = {"CT_ave": ct, "CP_ave": cp, "eta": ct / cp, "mass_kg": m,
                   "max_von_mises_Pa": von_mises(x)}
        return FakeEvaluation(values, {k: grads[k] for k in functions}, summary, 0.01, 0.02)

    def forward(self, cfg, thickness, out):
        """Write a ``flapshell simulate``-like results folder with synthetic histories."""
        self.forward_calls += 1
        self.forward_tolerances.append((cfg.solver.newton_tol, cfg.solver.coupling_tol))
        x = np.asarray(thickness) * 1e3
        ct, cp, _, _ = ct_cp(cfg, x)
        n = cfg.time.n_steps
        t = np.arange(1, n + 1) * cfg.dt
        tt = t / cfg.kinematics.period
        ph = 2 * np.pi * tt
        hist = {"step": np.arange(1, n + 1), "t": t, "t_over_T": tt,
                "beta": cfg.kinematics.beta_m * np.sin(ph),
                "CT": ct * (1 - np.cos(2 * ph)), "CP": cp * (1 - np.cos(2 * ph)),
                "tip_w_m": 0.01 * np.max(x) * np.sin(ph), "tip_ry_rad": 0.01 * np.cos(ph)}
        summary = {"kind": "flexible", "case": cfg.case, "CT_ave": ct, "CP_ave": cp,
                   "eta": ct / cp, "mass_kg": mass_kg(cfg, x), "max_von_mises_Pa": von_mises(x),
                   "max_von_mises_last_cycle_Pa": 0.5 * von_mises(x), "config": cfg.to_dict()}
        with results_folder(out) as tmp:
            write_summary(tmp, summary)
            write_history(tmp, hist)
        return summary


def _clip(v, lo, hi):
    return np.clip(v, lo, hi)


def max_thrust_optimum(cfg: Config, lo: float, hi: float) -> np.ndarray:
    """Closed-form (bisection) optimum of Eq. (28) for the fake physics, mm."""
    w, tau, _ = _data(cfg)
    target = np.sum(w * 0.5)

    def mean_x(lam):
        return np.sum(w * _clip(tau - lam / K, lo, hi))

    a, b = 0.0, 10.0
    assert mean_x(a) > target
    for _ in range(200):
        m = 0.5 * (a + b)
        a, b = (m, b) if mean_x(m) > target else (a, m)
    return _clip(tau - 0.5 * (a + b) / K, lo, hi)


def min_power_optimum(cfg: Config, lo: float, hi: float) -> np.ndarray:
    """Closed-form (bisection) optimum of Eq. (29) for the fake physics, mm."""
    w, tau, _ = _data(cfg)
    ct0 = ct_cp(cfg, np.full(w.size, 0.5))[0]

    def x_of(s):  # s = e / (mu k) >= 0: larger s, thinner, less thrust
        return _clip(tau - s, lo, hi)

    a, b = 0.0, 10.0
    assert ct_cp(cfg, x_of(a))[0] > ct0 > ct_cp(cfg, x_of(b))[0]
    for _ in range(200):
        m = 0.5 * (a + b)
        a, b = (m, b) if ct_cp(cfg, x_of(m))[0] > ct0 else (a, m)
    return x_of(0.5 * (a + b))


@dataclass
class WarmFakePhysics(FakePhysics):
    """:class:`FakePhysics` whose ``evaluate`` takes a warm start, as the real one does: each
    evaluation returns a stand-in trajectory (the design, in ``u``), and ``received`` records
    the design of the trajectory each call started from (None: a cold start), so that a test
    sees which warm start an evaluation got. Like the real solver's, the values depend on the
    start at round-off level (C_T by 1e-12 of the trajectory's sum): a resume equals the
    uninterrupted run bit for bit only with the same warm starts. ``delay`` (s) per
    evaluation spreads a run out in time (for the kill tests).
    """

    received: list = field(default_factory=list)
    delay: float = 0.0

    def evaluate(self, cfg, thickness, *, case=None, functions=("CT", "CP", "eta", "mass"),
                 progress=None, warm_start=None, stress_scale=None, stress_window=None):
        self.received.append(None if warm_start is None else warm_start.u.tobytes())
        if self.delay:
            time.sleep(self.delay)
        ev = super().evaluate(cfg, thickness, case=case, functions=functions, progress=progress,
                              stress_scale=stress_scale, stress_window=stress_window)
        if warm_start is not None:
            ct = ev.values["CT"] + 1e-12 * float(np.sum(warm_start.u))
            ev.values.update(CT=ct, eta=ct / ev.values["CP"])
            ev.summary.update(CT_ave=ct, eta=ct / ev.values["CP"])
        ev.warm_start = WarmStart(np.asarray(thickness, dtype=float).copy(), np.zeros(3))
        return ev
