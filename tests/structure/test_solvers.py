"""Static and generalized-alpha solvers: Sze (2004) benchmarks, damping, energy, order, tangent."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pathlib import Path

from flapshell.structure import solvers
from flapshell.structure.plates import nodes_where
from flapshell.verification import structure as vs

DATA = Path(__file__).resolve().parents[1] / "data" / "sze2004_cantilever_end_shear.csv"


def test_chung_hulbert_parameters():
    """rho_inf = 1 gives the trapezoidal values; rho_inf = 0.8 Eq. (25) of Chung & Hulbert (1993)."""
    assert solvers.gen_alpha_parameters(1.0) == pytest.approx((0.5, 0.5, 0.25, 0.5))
    am, af, b, g = solvers.gen_alpha_parameters(0.8)
    assert am == pytest.approx(0.6 / 1.8) and af == pytest.approx(0.8 / 1.8)
    assert g == pytest.approx(0.5 - am + af) and b == pytest.approx(0.25 * (1 - am + af) ** 2)
    with pytest.raises(ValueError, match="spectral_radius"):
        solvers.gen_alpha_parameters(1.5)


def test_sze_end_shear_whole_table():
    """Sze, Liu & Lo (2004) sec. 3.1 cantilever under end shear, 16x1 mesh: the whole table.
    Reference -U = 3.286, W = 6.698 at P_max (ABAQUS S4R; elastica 3.2894, 6.6996)."""
    ref = np.loadtxt(DATA, delimiter=",", comments="#", skiprows=6)
    got = vs.sze_end_shear(16, 1)
    np.testing.assert_allclose(got[:, 0], ref[:, 0])
    np.testing.assert_allclose(got[:, 2], ref[:, 2], rtol=0.01)
    np.testing.assert_allclose(got[2:, 1], ref[2:, 1], rtol=0.01)
    np.testing.assert_allclose(got[:2, 1], ref[:2, 1], rtol=0.03)
    assert got[-1, 1] == pytest.approx(3.286, rel=0.003) and got[-1, 2] == pytest.approx(6.698, rel=0.003)


def test_sze_end_moment_rolls_into_circle():
    """Sze et al. (2004) sec. 3.2: M_max = 2 pi EI/L rolls the strip into a full circle (exact elastica)."""
    rows = vs.sze_end_moment(16, 1, 40)
    for lam, mu, mu_ex, w, w_ex in rows[9::10]:
        assert mu == pytest.approx(mu_ex, abs=0.005 * 12.0)
        assert w == pytest.approx(w_ex, abs=0.005 * 12.0)
    assert np.hypot(rows[-1, 1] - 12.0, rows[-1, 3]) < 1e-3 * 12.0


def test_dynamic_tangent_matches_jacfwd_of_residual():
    """The assembled Newton matrix equals jax.jacfwd of the pure generalized-alpha residual,
    with damping, a spinning + accelerating frame (Euler, centrifugal, Coriolis)."""
    model = vs._strip(0.3, 0.1, 3, 1, 0.002, 1e9, 0.3, 1000.0, damping=15.0)
    rng = np.random.default_rng(4)
    n = model.n_nodes

    def rnd(s):
        return model.to_full(model.to_free(s * rng.normal(size=(n, 6))))

    un, vn, an, u1 = rnd(1e-3), rnd(1e-2), rnd(1.0), rnd(2e-3)
    params = solvers.gen_alpha_parameters(0.8)
    om, omd, off = jnp.array([3.0, -1.0, 2.0]), jnp.array([50.0, 10.0, -20.0]), jnp.array([0.0, 0.1, 0.0])
    dt = 1e-3
    coef = jnp.array([*params, dt, model.damping_alpha])
    kt = model.pattern.assemble(solvers._dynamic_kernel_jit(model.data, model.tri_jax, jnp.asarray(u1), jnp.asarray(un),
                                                            jnp.asarray(vn), jnp.asarray(an), jnp.asarray(model.thickness),
                                                            coef, om, omd, off)).toarray()

    def res(uf):
        r = solvers.gen_alpha_residual(model.to_full(uf) if False else jnp.zeros((n, 6)).reshape(-1).at[model.free].set(uf).reshape(n, 6),
                                       jnp.asarray(un), jnp.asarray(vn), jnp.asarray(an), jnp.asarray(model.thickness),
                                       jnp.zeros((n, 6)), om, omd, off, data=model.data, triangles=model.tri_jax, dt=dt,
                                       params=params, damping_alpha=model.damping_alpha)
        return r.reshape(-1)[model.free]

    jac = np.asarray(jax.jacfwd(res)(jnp.asarray(model.to_free(u1))))
    np.testing.assert_allclose(kt, jac, rtol=1e-9, atol=1e-9 * np.abs(jac).max())


def test_residual_differentiable_wrt_thickness():
    """jvp of the step residual along a thickness direction equals a central difference."""
    model = vs._strip(0.3, 0.1, 3, 1, 0.002, 1e9, 0.3, 1000.0, damping=5.0)
    n = model.n_nodes
    rng = np.random.default_rng(5)
    u1 = jnp.asarray(model.to_full(model.to_free(1e-3 * rng.normal(size=(n, 6)))))
    z = jnp.zeros((n, 6))
    params = solvers.gen_alpha_parameters(0.8)

    def r(t):
        return solvers.gen_alpha_residual(u1, z, z, z, t, z, jnp.array([5.0, 0, 0]), jnp.zeros(3), jnp.zeros(3),
                                          data=model.data, triangles=model.tri_jax, dt=1e-3, params=params,
                                          damping_alpha=5.0)

    t0 = jnp.asarray(model.thickness)
    dtv = jnp.asarray(rng.normal(size=t0.shape)) * 1e-4
    _, jv = jax.jvp(r, (t0,), (dtv,))
    fd = (r(t0 + 1e-3 * dtv) - r(t0 - 1e-3 * dtv)) / 2e-3
    np.testing.assert_allclose(jv, fd, rtol=1e-5, atol=1e-7 * float(jnp.abs(jv).max()))


def test_newton_failure_reports_step_and_history():
    """A diverging/unconverged step raises NewtonConvergenceError naming step, iterations, residuals."""
    model = vs._strip(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)  # same shapes as the Sze test: no recompilation
    tip = nodes_where(model.nodes, 0, 10.0)
    f = np.zeros((model.n_nodes, 6))
    f[tip, 2] = 2.0
    with pytest.raises(solvers.NewtonConvergenceError) as err:
        model.solve_static(f, n_steps=1, max_iter=2)
    assert err.value.step == 1 and err.value.iterations == 2 and len(err.value.residual_history) == 3
    assert "load step 1" in str(err.value)


def test_gen_alpha_step_rejects_backtrack_growth_below_one():
    model = vs._strip(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)
    state = solvers.initial_state(model)
    with pytest.raises(ValueError, match=r"backtrack_growth = 0.5 must be >= 1"):
        solvers.gen_alpha_step(model, state, 0.01, params=solvers.gen_alpha_parameters(0.5),
                               backtrack_growth=0.5)


def test_divergence_ratio_gives_up_early():
    """``divergence_ratio`` ends an attempt at the first residual norm above that multiple of
    the first one, and says so; without it the same step runs on (here it even converges: a
    suddenly applied tip load with a long step and no backtracking, whose first update grows
    the residual norm 6400-fold), which is why the coupling uses a large ratio, and never on
    its last attempt."""
    model = vs._strip(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)
    f = np.zeros((model.n_nodes, 6))
    f[nodes_where(model.nodes, 0, 10.0), 2] = 2.0
    state = solvers.initial_state(model)
    kw = dict(params=solvers.gen_alpha_parameters(0.5), external_force=f, predictor="constant",
              max_backtracks=0, step_index=1)
    _, rep = solvers.gen_alpha_step(model, state, 1.0, **kw)
    hist = rep.residual_history
    assert rep.iterations <= 12 and hist[1] > 1e3 * hist[0]
    with pytest.raises(solvers.NewtonConvergenceError, match=r"after 1 iterations \(diverged: residual norm "
                       r"[0-9.e+]+ times the first, above divergence_ratio = 1000\)") as err:
        solvers.gen_alpha_step(model, state, 1.0, divergence_ratio=1e3, **kw)
    assert err.value.residual_history == pytest.approx(hist[:2], rel=1e-12)
    with pytest.raises(ValueError, match=r"divergence_ratio = 1.0 must be None or > 1"):
        solvers.gen_alpha_step(model, state, 1.0, divergence_ratio=1.0, **kw)


def test_follower_load_auto_jacobian_converges_quadratically():
    """A follower (normal-to-element-0) tip load with the jax.jacfwd load Jacobian: Newton keeps
    quadratic convergence (the last residual ratios drop fast)."""
    from flapshell.structure.corotational import rotation_matrix

    model = vs._strip(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)
    tip = nodes_where(model.nodes, 0, 10.0)

    def load(lam, d):
        d = jnp.asarray(d)
        f = jnp.zeros((model.n_nodes, 6))
        for i in tip:
            nrm = rotation_matrix(d[i, 3:]) @ jnp.array([0.0, 0.0, 1.0])
            f = f.at[i, :3].set(0.5 * nrm)
        return f

    res = model.solve_static(load, n_steps=4, load_jacobian="auto")
    assert res.displacements[-1][tip, 2].mean() > 3.0
    assert max(res.iterations) <= 8


@pytest.mark.slow
def test_free_decay_rate():
    """Free decay under C = alpha M: envelope exp(-alpha t / 2) (modal Rayleigh damping)."""
    fd = vs.free_decay(periods=4.0, steps_per_period=40)
    assert fd["rate"] == pytest.approx(fd["rate_ref"], rel=0.01)


@pytest.mark.slow
def test_energy_conserved_rho1_linear_regime():
    """rho_inf = 1, no damping: energy conserved (Chung & Hulbert 1993)."""
    assert vs.energy_drift(periods=4.0, amplitude=1e-3)["drift"] < 1e-4


def test_second_order_in_time():
    """Generalized-alpha is second-order accurate (Chung & Hulbert 1993)."""
    assert vs.time_convergence_order((10, 20, 40), 160)["order"] == pytest.approx(2.0, abs=0.15)
