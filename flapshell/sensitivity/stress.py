"""A differentiable peak stress: the Kreisselmeier-Steinhauser aggregate of the surface von
Mises stress over the elements, both shell surfaces and the time steps of a window.

With s = sigma / scale over the n values sigma of the window (every element, bottom and top
surface, every step i of the window; :func:`flapshell.structure.outputs.von_mises_surfaces`,
the stress that ``simulate`` reports) and s_max their largest,

    KS = scale * ( s_max + ln( sum_k exp(rho (s_k - s_max)) ) / rho ),

a smooth upper bound of the peak stress: max <= KS <= max + scale ln(n) / rho, the gap
smaller where many values sit near the peak (:func:`ks_aggregate`). Its gradient with respect
to the thickness is one adjoint sweep (:func:`stress_gradient`): KS depends on step i only
through u_i and, explicitly, the thickness, so dKS/du_i enters the sweep as a cotangent of
u_i (the objective weights of the linear quantities are zero), and the explicit part is summed
over the window.

Windows: "last-cycle" (the periodic last cycle, the default; the first cycle carries the
start-up transient of the kinematics' ramp, an artefact of starting from rest) or "run"
(steps 1..N).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from flapshell.config import ConfigError
from flapshell.coupling import CoupledResult
from flapshell.sensitivity.adjoint import SweepReport, adjoint_sweeps
from flapshell.sensitivity.linearization import StepQuantities
from flapshell.structure.outputs import element_surface_von_mises, von_mises_surfaces

#: the windows of steps the aggregate covers
WINDOWS = ("last-cycle", "run")


def window_steps(n_steps: int, steps_per_cycle: int, window: str) -> range:
    """The step indices (into ``CoupledResult.steps``) of ``window`` (:data:`WINDOWS`)."""
    if window == "last-cycle":
        return range(n_steps - steps_per_cycle + 1, n_steps + 1)
    if window == "run":
        return range(1, n_steps + 1)
    raise ConfigError(f"stress window = {window!r} is not one of {WINDOWS}")


def ks_aggregate(values: np.ndarray, rho: float, scale: float) -> tuple[float, np.ndarray]:
    """KS aggregate (module docstring) of ``values`` (any shape, Pa) and its gradient dKS/dvalue
    (same shape; non-negative, summing to 1).
    """
    if not (rho > 0 and np.isfinite(rho)):
        raise ConfigError(f"KS parameter rho = {rho!r} must be a positive finite number")
    if not (scale > 0 and np.isfinite(scale)):
        raise ConfigError(f"KS stress scale = {scale!r} Pa must be a positive finite number")
    s = np.asarray(values, dtype=float) / scale
    s_max = float(s.max())
    e = np.exp(rho * (s - s_max))
    total = float(e.sum())
    return scale * (s_max + np.log(total) / rho), e / total


def _surface_von_mises(x_el, tri, d, thickness, e, nu):
    """(n_el, 2) Pa von Mises stress, bottom and top surface: the element function of
    :func:`~flapshell.structure.outputs.von_mises_surfaces` (the stress ``simulate`` reports).
    """
    return jax.vmap(element_surface_von_mises, in_axes=(0, 0, 0, None, None))(x_el, d[tri], thickness, e, nu)


@jax.jit
def _von_mises_vjp(x_el, tri, d, thickness, e, nu, w):
    _, f = jax.vjp(lambda dd, tt: _surface_von_mises(x_el, tri, dd, tt, e, nu), d, thickness)
    return f(w)


@dataclass
class StressAggregate:
    """The KS aggregate of a run: ``value`` (Pa), the true ``peak`` over the window (Pa), its
    step and element, the bound ``peak + scale ln(n) / rho``, and the settings.
    """

    value: float
    peak: float
    peak_step: int
    peak_element: int
    bound: float
    rho: float
    scale: float
    window: str


def _stresses(run: CoupledResult, steps) -> np.ndarray:
    return np.stack([von_mises_surfaces(run.model, run.steps[i].u) for i in steps])


def stress_aggregate(run: CoupledResult, rho: float = 50.0, scale: float = 1e8,
                     window: str = "last-cycle") -> tuple[StressAggregate, np.ndarray, range]:
    """The aggregate of ``run`` (module docstring), with dKS/dsigma (n_window, n_el, 2) and the
    window's steps. ``scale`` (Pa) makes the stresses dimensionless for rho; both are constants
    of the aggregate (its gradient holds them fixed).
    """
    cfg = run.config
    steps = window_steps(cfg.time.n_steps, cfg.time.steps_per_cycle, window)
    vm = _stresses(run, steps)
    ks, w = ks_aggregate(vm, rho, scale)
    k = int(np.argmax(vm))
    i, e, _ = np.unravel_index(k, vm.shape)
    peak = float(vm.max())
    agg = StressAggregate(ks, peak, steps[int(i)], int(e), peak + scale * np.log(vm.size) / rho, rho, scale,
                          window)
    return agg, w, steps


def stress_spec(run: CoupledResult, weights: np.ndarray, steps) -> tuple[tuple, np.ndarray]:
    """The :func:`~flapshell.sensitivity.adjoint.adjoint_sweeps` spec of the aggregate (no
    linear quantities; dKS/du_i of the window's ``steps``) and its explicit dKS/dthickness
    (n_el,), from the weights dKS/dsigma (n_window, n_el, 2) of :func:`stress_aggregate`.
    """
    model = run.model
    m = model.material
    args = (model.data.x_el, model.tri_jax)
    t = jnp.asarray(model.thickness)
    u_bar, t_bar = {}, np.zeros(model.n_elements)
    for n, i in enumerate(steps):
        du, dt_ = _von_mises_vjp(*args, jnp.asarray(run.steps[i].u), t, m.youngs_modulus, m.poisson_ratio,
                                 jnp.asarray(weights[n]))
        u_bar[i] = np.asarray(du)
        t_bar += np.asarray(dt_)
    return ((lambda i: _NO_QUANTITIES), u_bar.get), t_bar


#: the weights of the linear per-step quantities in the aggregate: none
_NO_QUANTITIES = StepQuantities(force=np.zeros(3), power=0.0, SE=0.0, KE=0.0, PD=0.0)


def stress_gradient(run: CoupledResult, rho: float = 50.0, scale: float = 1e8, window: str = "last-cycle",
                    tol: float = 1e-10) -> tuple[StressAggregate, np.ndarray, SweepReport]:
    """The aggregate of ``run`` and its gradient dKS/dthickness (n_el,) Pa/m: one adjoint sweep
    whose per-step input is the cotangent dKS/du_i of the window's steps (module docstring).
    """
    agg, w, steps = stress_aggregate(run, rho, scale, window)
    spec, t_bar = stress_spec(run, w, steps)
    grads, report = adjoint_sweeps(run, {"KS": spec}, tol=tol)
    return agg, grads["KS"] + t_bar, report
