"""Static Newton with load stepping: Sze (2004) benchmarks, follower loads, failures."""

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from flapshell.structure.newton import NewtonConvergenceError
from flapshell.structure.plates import nodes_where
from flapshell.structure.statics import solve_static
from flapshell.verification import structure as vs

DATA = Path(__file__).resolve().parents[1] / "data" / "sze2004_cantilever_end_shear.csv"


def test_sze_end_shear_whole_table():
    """Sze, Liu & Lo (2004) sec. 3.1 cantilever under end shear, 16x1 mesh: the whole table.
    Reference -U = 3.286, W = 6.698 at P_max (ABAQUS S4R; elastica 3.2894, 6.6996).
    """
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
    for _lam, mu, mu_ex, w, w_ex in rows[9::10]:
        assert mu == pytest.approx(mu_ex, abs=0.005 * 12.0)
        assert w == pytest.approx(w_ex, abs=0.005 * 12.0)
    assert np.hypot(rows[-1, 1] - 12.0, rows[-1, 3]) < 1e-3 * 12.0


def test_newton_failure_reports_step_and_history():
    """With cutbacks switched off (min_increment = 1 / n_steps), an unconverged increment raises
    NewtonConvergenceError naming the level, iterations and residuals; with them, the same
    solve converges by smaller increments.
    """
    model = vs.strip_model(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)  # same shapes as the Sze test: no recompilation
    tip = nodes_where(model.nodes, 0, 10.0)
    f = np.zeros((model.n_nodes, 6))
    f[tip, 2] = 2.0
    with pytest.raises(NewtonConvergenceError) as err:
        solve_static(model, f, n_steps=1, max_iter=2, min_increment=1.0)
    assert err.value.step == 1 and err.value.iterations == 2 and len(err.value.residual_history) == 3
    assert "load step 1" in str(err.value) and "min_increment = 1" in str(err.value)
    res = solve_static(model, f, n_steps=1, max_iter=2)
    assert res.cutbacks >= 1 and res.load_factors.tolist() == [0.0, 1.0]
    assert res.path[-1].converged and res.path[-1].lam_end == 1.0


def test_load_stepping_cuts_back_where_equal_increments_fail():
    """The Sze et al. (2004) sec. 3.1 strip (L = 10, b = 1, h = 0.1, end shear P_max = 4) on a
    16 x 4 mesh: with ten equal increments the displacement Newton iteration diverges at the
    second (1.9e-1 -> 1e3 -> ... -> 1e6 and on), so cutbacks off, the solve fails; with them it
    cuts that increment back, grows it again, lands on every requested level and ends at the
    reference deflection (ABAQUS S4R 6.698 / 3.286, elastica 6.6996 / 3.2894; this test's data
    file) within 0.3 %, and at every level within 1 % of the table. The mixed iteration (the
    default) takes the ten increments without a cutback (37 Newton iterations against 88), and
    even two (12 iterations; the displacement iteration fails there too), to the same
    deflections within the Newton tolerance.
    """
    ref = np.loadtxt(DATA, delimiter=",", comments="#", skiprows=6)
    model = vs.strip_model(10.0, 1.0, 16, 4, 0.1, 1.2e6, 0.0, 1.0)
    tip = nodes_where(model.nodes, 0, 10.0)
    ys = model.nodes[tip, 1]
    wts = np.ones(tip.size)
    wts[(ys == ys.min()) | (ys == ys.max())] = 0.5
    f = np.zeros((model.n_nodes, 6))
    f[tip, 2] = 4.0 * wts / wts.sum()
    with pytest.raises(NewtonConvergenceError, match="load step 2"):
        solve_static(model, f, n_steps=10, min_increment=0.1, mixed=False)
    res = solve_static(model, f, n_steps=10, mixed=False)
    assert res.cutbacks >= 1
    np.testing.assert_allclose(res.load_factors, np.linspace(0.0, 1.0, 11))
    done = [inc.lam_end for inc in res.path if inc.converged]
    assert all(np.any(np.isclose(done, lv, rtol=0, atol=1e-15)) for lv in res.load_factors[1:])
    assert all(b.lam_start == a.lam_end for a, b in zip([i for i in res.path if i.converged][:-1],
                                                         [i for i in res.path if i.converged][1:], strict=True))
    w, u = res.displacements[1:, tip, 2].mean(axis=1), -res.displacements[1:, tip, 0].mean(axis=1)
    assert w[-1] == pytest.approx(6.698, rel=0.003) and u[-1] == pytest.approx(3.286, rel=0.003)
    levels = np.isin(np.round(ref[:, 0], 12), np.round(res.load_factors[1:], 12))
    np.testing.assert_allclose(w, ref[levels, 2], rtol=0.01)
    scale = np.abs(res.displacements[-1]).max()
    for n in (10, 2):
        mixed = solve_static(model, f, n_steps=n, min_increment=1.0 / n)
        assert mixed.cutbacks == 0 and sum(mixed.iterations) < 0.5 * sum(res.iterations)
        assert np.abs(mixed.displacements[-1] - res.displacements[-1]).max() < 1e-6 * scale
    with pytest.raises(NewtonConvergenceError, match="load step 1"):
        solve_static(model, f, n_steps=2, min_increment=0.5, mixed=False)


def test_load_stepping_gives_up_at_min_increment_with_the_path():
    """An increment that cannot converge (a non-finite load) is halved down to min_increment,
    then the error names the load factor reached, the bound and the increments tried.
    """
    model = vs.strip_model(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)
    f = np.zeros((model.n_nodes, 6))
    f[nodes_where(model.nodes, 0, 10.0), 2] = np.inf
    with pytest.raises(NewtonConvergenceError) as err:
        solve_static(model, f, n_steps=2, min_increment=0.1)
    msg = str(err.value)
    assert "reached load factor 0 of 1" in msg and "min_increment = 0.1" in msg and "not finite" in msg
    assert "0 -> 0.5" in msg and "0 -> 0.125" in msg
    with pytest.raises(ValueError, match="min_increment"):
        solve_static(model, f, n_steps=2, min_increment=0.6)


def test_follower_load_auto_jacobian_converges_quadratically():
    """A follower (normal-to-element-0) tip load with the jax.jacfwd load Jacobian: Newton keeps
    quadratic convergence (the last residual ratios drop fast).
    """
    from flapshell.structure.corotational import rotation_matrix

    model = vs.strip_model(10.0, 1.0, 16, 1, 0.1, 1.2e6, 0.0, 1.0)
    tip = nodes_where(model.nodes, 0, 10.0)

    def load(lam, d):
        d = jnp.asarray(d)
        f = jnp.zeros((model.n_nodes, 6))
        for i in tip:
            nrm = rotation_matrix(d[i, 3:]) @ jnp.array([0.0, 0.0, 1.0])
            f = f.at[i, :3].set(0.5 * nrm)
        return f

    res = solve_static(model, load, n_steps=4, load_jacobian="auto")
    assert res.displacements[-1][tip, 2].mean() > 3.0
    assert max(res.iterations) <= 8
