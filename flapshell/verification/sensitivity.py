"""Verification cases of the design gradients (references: central finite differences of the full
coupled run, the direct method, the closed-form mass gradient).

Quick: the coarse wing (2 x 4 panels, one 20-step cycle, random thickness about 0.8 mm).
Full: adds the paper case (16 x 8 panels, 200 steps, case 1, uniform 0.5 mm).
Finite differences: thickness +/- eps d, d a seeded random direction with |d_e| ~ 1e-4 m,
eps = 1e-3; the forward runs converged to 1e-10 or tighter (Newton and sub-iterations).
"""

from __future__ import annotations

import numpy as np

from flapshell.config import Config, with_overrides
from flapshell.sensitivity import direct_derivatives, evaluate, mass_and_gradient
from flapshell.verification.records import Record

EPS = 1e-3


def coarse_config() -> Config:
    """The coarse wing: 2 x 4 panels, one 20-step cycle, Newton and coupling tolerances 1e-12."""
    return with_overrides(Config(), wing={"n_chord": 2, "n_span": 4}, time={"n_cycles": 1, "steps_per_cycle": 20},
                          solver={"newton_tol": 1e-12, "coupling_tol": 1e-12})


def paper_config() -> Config:
    """The paper's baseline (16 x 8 panels, 4 cycles of 50 steps) with Newton and coupling
    tolerances 1e-10.
    """
    return with_overrides(Config(), solver={"newton_tol": 1e-10, "coupling_tol": 1e-10})


def fd_check(cfg: Config, h: np.ndarray, seed: int, functions=("CT", "CP"), direct: bool = False) -> dict:
    """Adjoint, finite-difference (and optionally direct) directional derivatives along one direction."""
    d = 1e-4 * np.random.default_rng(seed).standard_normal(h.size)
    ev = evaluate(cfg, h, functions=functions, keep_run=direct)
    vp = evaluate(cfg, h + EPS * d, functions=()).values
    vm = evaluate(cfg, h - EPS * d, functions=()).values
    out = {f: {"adjoint": float(ev.gradients[f] @ d), "fd": (vp[f] - vm[f]) / (2 * EPS)} for f in functions}
    if direct:
        lin = [f for f in functions if f in ("CT", "CP", "CL")]
        dd, _ = direct_derivatives(ev.run, d[None], lin)
        for f in lin:
            out[f]["direct"] = float(dd[f][0])
    out["report"] = ev.report
    out["times"] = (ev.forward_time, ev.adjoint_time)
    return out


def cases(quick: bool = True) -> list[Record]:
    """Verification records of the design gradients (module docstring; quick: the coarse wing only)."""
    recs = []
    cfg = coarse_config()
    h = 8e-4 * (1.0 + 0.2 * np.random.default_rng(0).standard_normal(16))
    r = fd_check(cfg, h, seed=3, functions=("CT", "CP", "eta"), direct=True)
    src = "central finite difference of the full coupled run (eps = 1e-3 along |d| ~ 1e-4 m)"
    for f in ("CT", "CP", "eta"):
        recs.append(Record(f"gradient {f}, coarse 2x4 / 20 steps", "adjoint . d", r[f]["fd"], r[f]["adjoint"],
                           1e-5, src))
    for f in ("CT", "CP"):
        recs.append(Record(f"adjoint vs direct {f}, coarse", "adjoint . d", r[f]["direct"], r[f]["adjoint"], 1e-8,
                           "direct method (paper Eq. 23, forward mode)"))
    d = np.random.default_rng(5).standard_normal(16)
    m0, g = mass_and_gradient(cfg, h)
    m1, _ = mass_and_gradient(cfg, h + 1e-6 * d)
    recs.append(Record("mass gradient, coarse", "dmass . d", (m1 - m0) / 1e-6, float(g @ d), 1e-8,
                       "difference of the closed-form mass (linear in h)"))
    if not quick:
        cfg = paper_config()
        h = np.full(256, cfg.material.thickness)
        r = fd_check(cfg, h, seed=11, functions=("CT", "CP"))
        for f in ("CT", "CP"):
            recs.append(Record(f"gradient {f}, paper case 1 (16x8, 200 steps)", "adjoint . d", r[f]["fd"],
                               r[f]["adjoint"], 1e-4, src))
    return recs
