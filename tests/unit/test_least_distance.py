"""The filter's QPs as least-distance problems (groundstation.control.least_distance): the answers against
quadprog's (Goldfarb-Idnani, an independent exact method), Farkas certificates exactly where the rows conflict,
and every check refusing what it exists to refuse (each test fails when its check is removed)."""

from __future__ import annotations

import numpy as np
import pytest
import quadprog

from groundstation.control import least_distance as ld
from groundstation.control.least_distance import Conflict, Projection, Relaxed


def _quadprog_projection(z0: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray | None:
    try:
        return quadprog.solve_qp(2.0 * np.eye(len(z0)), 2.0 * z0, c.T, d)[0]
    except ValueError:  # "constraints are inconsistent, no solution"
        return None


def _quadprog_relaxed(z0: np.ndarray, c: np.ndarray, d: np.ndarray, n_rows: int, w: np.ndarray) -> np.ndarray:
    """min |z - z0|^2 + sum w s^2 s.t. c_i z + s_i >= d_i (i < n_rows), s >= 0, c_j z >= d_j (j >= n_rows)."""
    n_env = len(d) - n_rows
    p = np.diag(np.concatenate([np.full(4, 2.0), 2.0 * w]))
    q = np.concatenate([2.0 * z0, np.zeros(n_rows)])
    a = np.vstack([np.hstack([c[:n_rows], np.eye(n_rows)]), np.hstack([np.zeros((n_rows, 4)), np.eye(n_rows)]),
                   np.hstack([c[n_rows:], np.zeros((n_env, n_rows))])])
    b = np.concatenate([d[:n_rows], np.zeros(n_rows), d[n_rows:]])
    return quadprog.solve_qp(p, q, a.T, b)[0][:4]


def _box(half: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """An envelope in z: |z_j| <= half, as C z >= d."""
    e = np.eye(4)
    return np.vstack([e, -e]), np.full(8, -half)


def _unit_rows(rng: np.random.Generator, k: int) -> np.ndarray:
    g = rng.normal(size=(k, 4))
    return g / np.linalg.norm(g, axis=1)[:, None]


def _all(d: np.ndarray) -> np.ndarray:
    return np.arange(len(d))


def test_projections_match_quadprog_and_conflicts_are_certified_exactly_where_quadprog_finds_none():
    rng = np.random.default_rng(7)
    env_c, env_d = _box()
    kinds = {"solved": 0, "conflict": 0}
    for _ in range(2000):
        k = int(rng.integers(1, 8))
        c = np.vstack([_unit_rows(rng, k), env_c])
        d = np.concatenate([rng.uniform(-0.5, 1.2, k), env_d])
        z0 = rng.normal(scale=0.5, size=4)
        found = ld.project(z0, c, d, 1.0 + np.abs(d), _all(d))
        best = _quadprog_projection(z0, c, d)
        if best is None:
            assert isinstance(found, Conflict)  # (no thin conflicts here: 0.0 < MIN_GAP never drawn)
            kinds["conflict"] += 1
            y = found.certificate
            assert (y >= 0).all() and np.abs(c.T @ y).max() < 1e-9 * y.sum() and d @ y >= 1.0 - 1e-9
        else:
            assert isinstance(found, Projection), found
            assert np.abs(found.z - best).max() < 1e-8
            assert (c @ found.z >= d - 1e-9 * (1 + np.abs(d))).all()
            kinds["solved"] += 1
    assert kinds["solved"] > 300 and kinds["conflict"] > 300, kinds


def test_relaxed_answers_match_quadprog():
    rng = np.random.default_rng(11)
    env_c, env_d = _box(0.3)
    for _ in range(1000):
        k = int(rng.integers(1, 10))
        c = np.vstack([_unit_rows(rng, k), env_c])
        d = np.concatenate([rng.uniform(-0.2, 0.6, k), env_d])  # often beyond the envelope: slack needed
        w = 10.0 ** rng.uniform(0.0, 5.0, k)  # the filter's weights span 1e3-1e5
        z0 = rng.normal(scale=0.2, size=4)
        found = ld.relax(z0, c, d, 1.0 + np.abs(d), k, w, _all(d))
        assert isinstance(found, Relaxed)
        assert np.abs(found.z - _quadprog_relaxed(z0, c, d, k, w)).max() < 1e-8
        assert (found.slack >= 0).all() and (c[k:] @ found.z >= d[k:] - 1e-9).all()  # the envelope stays hard
        assert (c[:k] @ found.z + found.slack >= d[:k] - 1e-9 * (1 + np.abs(d[:k]))).all()


def test_rows_that_are_not_given_are_not_constraints():
    """Only the `rows` given (the bounded ones) bind: an unbounded row (-1e30) left out changes nothing."""
    c = np.vstack([np.eye(4)[0], np.eye(4)[1]])
    d = np.array([0.5, -1e30])
    found = ld.project(np.zeros(4), c, d, 1.0 + np.abs(d), np.array([0]))
    assert isinstance(found, Projection) and np.allclose(found.z, [0.5, 0, 0, 0], atol=1e-12)


def test_constructed_conflicts_and_feasible_sets():
    e = np.eye(4)
    c = np.vstack([e[0], -e[0], e[1], -e[1], e[2]])

    def conflict(d: np.ndarray, rows: list[int]) -> bool:
        return isinstance(ld.project(np.zeros(4), c, d, 1.0 + np.abs(d), np.array(rows)), Conflict)
    d = np.array([0.3, -0.1, 0.0, 0.0, 0.0])  # x >= 0.3 and x <= 0.1: no solution
    assert conflict(d, [0, 1]) and conflict(d, [0, 1, 2, 3, 4])
    found = ld.project(np.zeros(4), c, d, 1.0 + np.abs(d), np.arange(5))
    assert isinstance(found, Conflict) and np.flatnonzero(found.certificate).tolist() == [0, 1]  # the rows in conflict
    assert not conflict(np.array([0.1, -0.3, 0, 0, 0.0]), [0, 1])  # 0.1 <= x <= 0.3: feasible
    assert not conflict(d, [0, 2, 4])  # independent rows in R^4: always feasible
    normals = np.vstack([e, -np.ones(4) / 2.0])  # a simplex's five facets: their normals sum to 0
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    pushed = ld.project(np.zeros(4), normals, np.full(5, 0.2), np.full(5, 1.2), np.arange(5))
    assert isinstance(pushed, Conflict)
    pulled = ld.project(np.zeros(4), normals, np.full(5, -0.2), np.full(5, 1.2), np.arange(5))
    assert isinstance(pulled, Projection) and np.allclose(pulled.z, 0.0)  # 0 is inside: the projection is itself


def test_a_conflict_thinner_than_min_gap_is_left_to_osqp():
    """x >= g and x <= -g with 2 g below MIN_GAP: infeasible, but within OSQP's tolerances of feasible, so neither
    an answer nor a certificate; with 2 g well above it, a certificate."""
    c = np.vstack([np.eye(4)[0], -np.eye(4)[0]])
    for gap, expected in ((0.2 * ld.MIN_GAP, type(None)), (10.0 * ld.MIN_GAP, Conflict)):
        d = np.array([gap / 2, gap / 2])
        assert isinstance(ld.project(np.zeros(4), c, d, 1.0 + np.abs(d), np.arange(2)), expected)


@pytest.mark.parametrize("wrong", ["a row left out", "a slack row held", "a residual no NNLS optimum has"])
def test_wrong_multipliers_are_refused(monkeypatch: pytest.MonkeyPatch, wrong: str) -> None:
    """The answer is rebuilt from NNLS's multipliers and checked, never trusted: multipliers that leave a violated
    row out (the point breaks it), hold a row that is not tight (complementary slackness fails), or a residual
    that cannot be an NNLS optimum's, give no answer. Without the checks each is taken."""
    c = np.vstack([np.eye(4)[0], np.eye(4)[1]])
    d = np.array([0.5, -0.5])  # x >= 0.5 binds at z0 = 0; y >= -0.5 does not
    true_u = {"a row left out": np.array([0.0, 0.0]), "a slack row held": np.array([0.5, 0.3]) / 1.25,
              "a residual no NNLS optimum has": np.array([0.5, 0.0])}[wrong]
    r_n = {"a residual no NNLS optimum has": 0.3}.get(wrong, -0.8)
    monkeypatch.setattr(ld, "least_distance", lambda g, h: (true_u, r_n))
    assert ld.project(np.zeros(4), c, d, 1.0 + np.abs(d), np.arange(2)) is None
    assert ld.relax(np.zeros(4), c, d, 1.0 + np.abs(d), 2, np.array([1e3, 1e3]), np.arange(2)) is None


def test_wrong_certificates_are_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    """A candidate certificate is checked too: one whose rows do not cancel (C' u != 0) proves nothing."""
    c = np.vstack([np.eye(4)[0], -np.eye(4)[1]])
    d = np.array([0.5, 0.5])  # feasible (x >= 0.5, y <= -0.5)
    monkeypatch.setattr(ld, "least_distance", lambda g, h: (np.array([1.0, 1.0]), 0.0))
    assert ld.project(np.zeros(4), c, d, 1.0 + np.abs(d), np.arange(2)) is None


def test_the_previous_active_set_is_taken_only_where_it_is_the_optimum():
    """`project_on` with the optimum's own active rows gives the optimum; with a row too many (its multiplier would
    be negative: the point is pulled onto a row that does not bind) or a row too few (the point breaks a row) it
    gives nothing, and `project` answers instead."""
    rng = np.random.default_rng(5)
    env_c, env_d = _box()
    checked = {"same": 0, "too many": 0, "too few": 0}
    for _ in range(1000):
        k = int(rng.integers(2, 8))
        c = np.vstack([_unit_rows(rng, k), env_c])
        d = np.concatenate([rng.uniform(-0.5, 0.8, k), env_d])
        z0 = rng.normal(scale=0.5, size=4)
        rows = _all(d)
        found = ld.project(z0, c, d, 1.0 + np.abs(d), rows)
        if not isinstance(found, Projection):
            continue
        active = rows[found.multipliers > 0]
        if not 1 <= len(active) <= 3:
            continue
        again = ld.project_on(z0, c, d, 1.0 + np.abs(d), rows, active)
        assert again is not None and np.abs(again.z - found.z).max() < 1e-9
        checked["same"] += 1
        slack_rows = rows[(c @ found.z - d) > 1e-3]
        if len(slack_rows):
            held = np.sort(np.append(active, slack_rows[0]))
            assert ld.project_on(z0, c, d, 1.0 + np.abs(d), rows, held) is None
            checked["too many"] += 1
        if len(active) >= 2:
            assert ld.project_on(z0, c, d, 1.0 + np.abs(d), rows, active[1:]) is None
            checked["too few"] += 1
    assert min(checked.values()) > 50, checked
