"""OsqpProblem: the extension's own calls give what osqp's public update/solve give, on the HOCBF's kind of QP."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from groundstation.control.qp_solver import OsqpProblem

SETTINGS = {"verbose": False, "eps_abs": 1e-8, "eps_rel": 1e-8, "polishing": True, "warm_starting": True,
            "scaling": 0}


def problem(public: bool, n_rows: int = 6) -> OsqpProblem:
    a = sp.csc_matrix(np.vstack([np.ones((n_rows, 4)), np.eye(4)]))
    lower = np.concatenate([np.zeros(n_rows), -1e30 * np.ones(4)])
    upper = np.concatenate([1e30 * np.ones(n_rows), np.ones(4)])
    qp = OsqpProblem(sp.csc_matrix(2.0 * np.eye(4)), np.zeros(4), a, lower, upper, **SETTINGS)
    if public:
        qp._ext = None
    return qp


def entry_indices(n_rows: int) -> np.ndarray:
    a = sp.csc_matrix(np.vstack([np.ones((n_rows, 4)), np.eye(4)]))
    index = np.empty((n_rows, 4), dtype=np.int64)
    for j in range(4):
        for k in range(a.indptr[j], a.indptr[j + 1]):
            if a.indices[k] < n_rows:
                index[a.indices[k], j] = k
    return index.ravel()


def test_the_direct_calls_are_used_with_this_osqp():
    assert problem(public=False).direct
    assert not problem(public=True).direct


def test_direct_and_public_calls_give_the_same_sequence_of_solutions():
    rng = np.random.default_rng(3)
    direct, public = problem(False), problem(True)
    idx = entry_indices(6)
    statuses = set()
    for _ in range(300):  # a sequence: the warm starts must evolve alike too
        rows = rng.normal(size=(6, 4))
        rows /= np.linalg.norm(rows, axis=1)[:, None]
        lower = np.concatenate([rng.normal(scale=0.8, size=6), -1e30 * np.ones(4)])
        q = -2.0 * rng.normal(size=4)
        results = []
        for qp in (direct, public):
            qp.update(q, lower, rows.ravel(), idx)
            results.append(qp.solve())
        (s1, i1, x1), (s2, i2, x2) = results
        statuses.add(s1)
        assert s1 == s2 and i1 == i2
        np.testing.assert_array_equal(x1, x2)
    assert "solved" in statuses and "primal infeasible" in statuses  # both outcomes were exercised


def test_the_solution_is_a_copy_that_a_later_solve_does_not_change():
    qp = problem(False)
    idx = entry_indices(6)
    rows = np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (6, 1))
    qp.update(np.zeros(4), np.concatenate([np.full(6, 0.5), -1e30 * np.ones(4)]), rows.ravel(), idx)
    _, _, first = qp.solve()
    kept = first.copy()
    qp.update(np.zeros(4), np.concatenate([np.full(6, 0.9), -1e30 * np.ones(4)]), rows.ravel(), idx)
    _, _, second = qp.solve()
    np.testing.assert_array_equal(first, kept)
    assert abs(first[0] - 0.5) < 1e-6 and abs(second[0] - 0.9) < 1e-6
