"""NewtonFactor: the checked diagonal-pivot LU of a Newton matrix, plain and transposed solves."""

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from flapshell.structure.newton import NewtonFactor


def _matrix(n: int = 40, seed: int = 0):
    """A sparse matrix with a dominant symmetric positive part and a skew (gyroscopic-like) part."""
    rng = np.random.default_rng(seed)
    a = sp.random(n, n, density=0.15, random_state=seed).toarray()
    sym = a + a.T + n * np.eye(n)
    skew = rng.standard_normal((n, n)) * (sym != 0)
    return sp.csc_matrix(sym + 0.3 * (skew - skew.T))


def test_plain_and_transposed_solves_match_a_dense_solve():
    k = _matrix()
    r = np.random.default_rng(1).standard_normal(k.shape[0])
    lu = NewtonFactor(k)
    dense = k.toarray()
    np.testing.assert_allclose(lu.solve(r), np.linalg.solve(dense, r), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(lu.solve(r, trans="T"), np.linalg.solve(dense.T, r), rtol=1e-12, atol=1e-14)


def test_check_every_false_checks_only_the_first_solve():
    k = _matrix()
    r = np.ones(k.shape[0])
    every, once = NewtonFactor(k), NewtonFactor(k, check_every=False)
    every.solve(r)
    once.solve(r, trans="T")
    assert not every.checked  # the forward's Newton solves check each time
    assert once.checked       # a preconditioner's, only the first


def test_an_unstable_diagonal_pivot_is_refactored_for_the_transposed_solve_too():
    # tiny diagonal pivots in any order: diagonal pivoting alone loses the solution's digits
    k = sp.csc_matrix(np.array([[1e-20, 1.0, 0.0], [2.0, 1e-20, 0.0], [0.0, 0.0, 3.0]]))
    r = np.array([1.0, 2.0, 3.0])
    raw = spla.splu(k, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    assert np.max(np.abs(k @ raw.solve(r) - r)) > 1e-6  # the fast path alone fails here
    for trans, dense in (("N", k.toarray()), ("T", k.toarray().T)):
        lu = NewtonFactor(k)
        x = lu.solve(r, trans=trans)
        np.testing.assert_allclose(x, np.linalg.solve(dense, r), rtol=1e-12)
        assert lu.checked  # set only by the refactoring with partial pivoting (check_every=True)
