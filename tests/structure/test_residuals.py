"""The generalized-alpha parameters and the step residual: its tangent and its thickness derivative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flapshell.structure import residuals
from flapshell.verification import structure as vs


def test_chung_hulbert_parameters():
    """rho_inf = 1 gives the trapezoidal values; rho_inf = 0.8 Eq. (25) of Chung & Hulbert (1993)."""
    assert residuals.gen_alpha_parameters(1.0) == pytest.approx((0.5, 0.5, 0.25, 0.5))
    am, af, b, g = residuals.gen_alpha_parameters(0.8)
    assert am == pytest.approx(0.6 / 1.8) and af == pytest.approx(0.8 / 1.8)
    assert g == pytest.approx(0.5 - am + af) and b == pytest.approx(0.25 * (1 - am + af) ** 2)
    with pytest.raises(ValueError, match="spectral_radius"):
        residuals.gen_alpha_parameters(1.5)


def test_dynamic_tangent_matches_jacfwd_of_residual():
    """The assembled Newton matrix equals jax.jacfwd of the pure generalized-alpha residual,
    with damping, a spinning + accelerating frame (Euler, centrifugal, Coriolis).
    """
    model = vs.strip_model(0.3, 0.1, 3, 1, 0.002, 1e9, 0.3, 1000.0, damping=15.0)
    rng = np.random.default_rng(4)
    n = model.n_nodes

    def rnd(s):
        return model.to_full(model.to_free(s * rng.normal(size=(n, 6))))

    un, vn, an, u1 = rnd(1e-3), rnd(1e-2), rnd(1.0), rnd(2e-3)
    params = residuals.gen_alpha_parameters(0.8)
    om, omd, off = jnp.array([3.0, -1.0, 2.0]), jnp.array([50.0, 10.0, -20.0]), jnp.array([0.0, 0.1, 0.0])
    dt = 1e-3
    coef = jnp.array([*params, dt, model.damping_alpha])
    kt = model.pattern.assemble(residuals.dynamic_tangents(model.data, model.tri_jax, jnp.asarray(u1), jnp.asarray(un),
                                                            jnp.asarray(vn), jnp.asarray(an),
                                                            jnp.asarray(model.thickness),
                                                            coef, om, omd, off)).toarray()

    def res(uf):
        r = residuals.gen_alpha_residual(
            model.to_full(uf) if False else jnp.zeros((n, 6)).reshape(-1).at[model.free].set(uf).reshape(n, 6),
            jnp.asarray(un), jnp.asarray(vn), jnp.asarray(an), jnp.asarray(model.thickness),
            jnp.zeros((n, 6)), om, omd, off, data=model.data, triangles=model.tri_jax, dt=dt,
            params=params, damping_alpha=model.damping_alpha)
        return r.reshape(-1)[model.free]

    jac = np.asarray(jax.jit(jax.jacfwd(res))(jnp.asarray(model.to_free(u1))))  # compiled, not op by op
    np.testing.assert_allclose(kt, jac, rtol=1e-9, atol=1e-9 * np.abs(jac).max())


def test_residual_differentiable_wrt_thickness():
    """Jvp of the step residual along a thickness direction equals a central difference."""
    model = vs.strip_model(0.3, 0.1, 3, 1, 0.002, 1e9, 0.3, 1000.0, damping=5.0)
    n = model.n_nodes
    rng = np.random.default_rng(5)
    u1 = jnp.asarray(model.to_full(model.to_free(1e-3 * rng.normal(size=(n, 6)))))
    z = jnp.zeros((n, 6))
    params = residuals.gen_alpha_parameters(0.8)

    def r(t):
        return residuals.gen_alpha_residual(u1, z, z, z, t, z, jnp.array([5.0, 0, 0]), jnp.zeros(3), jnp.zeros(3),
                                          data=model.data, triangles=model.tri_jax, dt=1e-3, params=params,
                                          damping_alpha=5.0)

    t0 = jnp.asarray(model.thickness)
    dtv = jnp.asarray(rng.normal(size=t0.shape)) * 1e-4
    _, jv = jax.jit(lambda t, dt_: jax.jvp(r, (t,), (dt_,)))(t0, dtv)
    r_c = jax.jit(r)  # compiled once, not op by op
    fd = (r_c(t0 + 1e-3 * dtv) - r_c(t0 - 1e-3 * dtv)) / 2e-3
    np.testing.assert_allclose(jv, fd, rtol=1e-5, atol=1e-7 * float(jnp.abs(jv).max()))
