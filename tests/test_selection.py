"""Measurement configuration selection (MCS): differential evolution and the exchange algorithm."""

from __future__ import annotations

import itertools
import math
import re

import numpy as np
import pytest

from robocal import observability as obs
from robocal import selection as sel


def known_optimum_problem(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """N = 24 configurations (r = 2 rows, p = 4): 4 strong ones and 20 weak near-duplicates.

    The strong configurations have rows 2·e_a, 2·e_b with pairs (1,2), (3,4), (1,3), (2,4): together M = 8·I.
    Any 4 configurations have trace(M) ≤ 32, and trace(M⁻¹) ≥ p²/trace(M), so O6 ≤ sqrt(8) with equality only
    for the 4 strong ones.
    """
    rng = np.random.default_rng(seed)
    e = np.eye(4)
    strong = np.stack([2 * e[[a, b]] for a, b in ((0, 1), (2, 3), (0, 2), (1, 3))])
    weak = 0.3 * (e[[0, 1]][None] + 0.05 * rng.normal(size=(20, 2, 4)))
    J = np.concatenate([strong, weak])
    perm = rng.permutation(24)
    J = J[perm]
    best = np.sort(np.flatnonzero(perm < 4))  # positions of the strong configurations
    return J, best


def random_problem(seed: int, n: int = 40, r: int = 2, p: int = 8) -> np.ndarray:
    """Kinematics-like stack: smooth functions of a random pose, unequal column scales, then column-scaled."""
    rng = np.random.default_rng(seed)
    pose = rng.uniform(-1, 1, (n, 3))
    freq = rng.normal(0, 1.5, (p, 3))
    phase = rng.uniform(0, 2 * np.pi, (r, p))
    J = np.sin(np.einsum("nk,pk->np", pose, freq)[:, None, :] + phase) * rng.uniform(0.2, 1.0, (n, 1, 1))
    return obs.scale_columns(J)[0]


def info(J: np.ndarray, idx: np.ndarray) -> np.ndarray:
    rows = J[idx].reshape(-1, J.shape[2])
    return rows.T @ rows


# ------------------------------------------------------------------------------------------ known optimum


def test_exchange_finds_known_optimum() -> None:
    J, best = known_optimum_problem()
    res = sel.select_exchange(J, 4)
    np.testing.assert_array_equal(res.indices, best)
    assert res.value == pytest.approx(math.sqrt(8.0), rel=1e-12)
    assert res.index == "O6" and res.method == "exchange"


def test_de_finds_known_optimum() -> None:
    J, best = known_optimum_problem()
    res = sel.select_de(J, 4, seed=0, maxiter=100, popsize=2)
    np.testing.assert_array_equal(res.indices, best)
    assert res.value == pytest.approx(math.sqrt(8.0), rel=1e-12)
    assert res.method == "de" and res.n_evaluations > 0


def test_brute_force_optimum_small_problem() -> None:
    J = random_problem(1, n=11, p=5)
    values = {c: sel.subset_index(J, np.array(c)) for c in itertools.combinations(range(11), 4)}
    best = max(values.values())
    assert sel.select_exchange(J, 4).value == pytest.approx(best, rel=1e-12)
    assert sel.select_de(J, 4, seed=2, maxiter=60, popsize=3).value == pytest.approx(best, rel=1e-12)


# -------------------------------------------------------------------------------- exchange local optimality


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exchange_at_least_as_good_as_de_on_o6(seed: int) -> None:
    J = random_problem(seed, n=40, p=8)
    ex = sel.select_exchange(J, 12)
    de = sel.select_de(J, 12, seed=seed, maxiter=60)
    assert ex.value >= de.value - 1e-12
    # and both beat a random subset clearly
    rnd = sel.subset_index(J, np.random.default_rng(seed).choice(40, 12, replace=False))
    assert de.value > rnd and ex.value > rnd


@pytest.mark.parametrize("r", [1, 2, 3])
def test_exchange_o6_is_swap_optimal_and_rank_updates_match_direct(r: int) -> None:
    J = random_problem(3, n=30, r=r, p=6)
    res = sel.select_exchange(J, 8)
    M = info(J, res.indices)
    tr = np.trace(np.linalg.inv(M))
    assert res.value == pytest.approx(math.sqrt(6 / tr), rel=1e-12)
    A = np.einsum("nri,nrj->nij", J, J)
    out = np.setdiff1d(np.arange(30), res.indices)
    for j in res.indices:
        for c in out:
            assert np.trace(np.linalg.inv(M - A[j] + A[c])) >= tr - 1e-10
    # the Woodbury swap gains equal direct recomputation
    B = np.linalg.inv(M)
    gain_a = sel._swap_gains(J, B, res.indices, out, "A")
    gain_d = sel._swap_gains(J, B, res.indices, out, "D")
    for j, c in [(0, 0), (3, 5), (7, 21)]:
        Mn = M - A[res.indices[j]] + A[out[c]]
        assert gain_a[j, c] == pytest.approx(tr - np.trace(np.linalg.inv(Mn)), rel=1e-9, abs=1e-12)
        assert gain_d[j, c] == pytest.approx(np.linalg.slogdet(Mn)[1] - np.linalg.slogdet(M)[1], abs=1e-10)


@pytest.mark.parametrize("name", ["O1", "O3", "O5"])
def test_exchange_other_indices_are_swap_optimal(name: str) -> None:
    J = random_problem(4, n=24, p=6)
    res = sel.select_exchange(J, 6, name)
    assert res.index == name
    assert res.value == pytest.approx(obs.index(J[res.indices].reshape(-1, 6), name, 6), rel=1e-12)
    out = np.setdiff1d(np.arange(24), res.indices)
    for j in res.indices:
        for c in out:
            swapped = np.append(np.setdiff1d(res.indices, [j]), c)
            assert sel.subset_index(J, swapped, name) <= res.value * (1 + 1e-9)
    de = sel.select_de(J, 6, name, seed=0, maxiter=40)
    assert res.value >= de.value - 1e-12


def test_exchange_o6_with_other_v_uses_exact_refinement() -> None:
    J = random_problem(5, n=24, p=6)
    r4 = sel.select_exchange(J, 6, V=4.0)
    assert r4.value == pytest.approx(obs.index(J[r4.indices].reshape(-1, 6), "O6", 6, V=4.0), rel=1e-12)
    out = np.setdiff1d(np.arange(24), r4.indices)
    for j in r4.indices[:3]:
        for c in out:
            swapped = np.append(np.setdiff1d(r4.indices, [j]), c)
            assert sel.subset_index(J, swapped, V=4.0) <= r4.value * (1 + 1e-9)


# -------------------------------------------------------------------------------------- result contents


def test_result_fields_and_histories() -> None:
    J = random_problem(6)
    de = sel.select_de(J, 10, seed=1, maxiter=25)
    assert de.indices.dtype == np.intp
    assert np.array_equal(de.indices, np.unique(de.indices)) and de.indices.size == 10  # sorted, distinct
    assert len(de.history) == 25  # one per generation (tol = 0 runs all)
    assert all(b >= a - 1e-12 for a, b in zip(de.history, de.history[1:], strict=False))
    assert de.history[-1] == pytest.approx(de.value, rel=1e-9)
    assert de.n_evaluations == 40 * 26  # population (popsize·N) × (initial + 25 generations)
    assert de.time_s > 0
    ex = sel.select_exchange(J, 10)
    assert np.array_equal(ex.indices, np.unique(ex.indices)) and ex.indices.size == 10
    assert all(b > a for a, b in zip(ex.history, ex.history[1:], strict=False))
    assert ex.history[-1] == pytest.approx(ex.value, rel=1e-9)
    with pytest.raises(AttributeError):
        ex.value = 0.0  # type: ignore[misc]


def test_de_seeded_reproducibility() -> None:
    J = random_problem(7)
    a = sel.select_de(J, 10, seed=5, maxiter=20)
    b = sel.select_de(J, 10, seed=5, maxiter=20)
    c = sel.select_de(J, 10, seed=6, maxiter=20)
    np.testing.assert_array_equal(a.indices, b.indices)
    assert a.history == b.history
    assert a.history != c.history


def test_de_workers_2_matches_workers_1() -> None:
    J = random_problem(8, n=30)
    a = sel.select_de(J, 8, seed=3, maxiter=10)
    b = sel.select_de(J, 8, seed=3, maxiter=10, workers=2)
    np.testing.assert_array_equal(a.indices, b.indices)
    assert a.history == pytest.approx(b.history, rel=1e-12)
    assert a.n_evaluations == b.n_evaluations


# ------------------------------------------------------------------------------------------------- groups


def test_per_group_counts_pooled() -> None:
    J = random_problem(9, n=30)
    groups = np.repeat(np.array(["P1", "P2", "P3"]), 10)
    kpg = {"P1": 2, "P2": 3, "P3": 5}
    for res in (
        sel.select_exchange(J, 10, groups=groups, k_per_group=kpg),
        sel.select_de(J, 10, seed=0, maxiter=20, groups=groups, k_per_group=kpg),
    ):
        labels, counts = np.unique(groups[res.indices], return_counts=True)
        assert dict(zip(labels.tolist(), counts.tolist(), strict=True)) == kpg
        assert res.per_group == {}
    # the constrained optimum cannot beat the unconstrained one
    assert sel.select_exchange(J, 10, groups=groups, k_per_group=kpg).value <= sel.select_exchange(J, 10).value


def test_groups_even_split_and_missing_labels() -> None:
    J = random_problem(10, n=22)
    groups = np.array([0] * 2 + [1] * 10 + [2] * 10)
    res = sel.select_exchange(J, 12, groups=groups)  # sizes (2, 10, 10): 12 → (2, 5, 5)
    assert np.bincount(groups[res.indices], minlength=3).tolist() == [2, 5, 5]
    res = sel.select_exchange(J, 10, groups=groups)  # 10 → (2, 4, 4)
    assert np.bincount(groups[res.indices], minlength=3).tolist() == [2, 4, 4]
    res = sel.select_exchange(J, 6, groups=groups, k_per_group={2: 6})  # group 0 and 1 get none
    assert np.all(groups[res.indices] == 2)


def test_per_group_independent() -> None:
    J = random_problem(11, n=30, p=6)
    groups = np.repeat(np.array(["P1", "P2"]), 15)
    kpg = {"P1": 4, "P2": 6}
    res = sel.select_exchange(J, 10, groups=groups, k_per_group=kpg, pooled=False)
    assert set(res.per_group) == {"P1", "P2"}
    for lab, off in (("P1", 0), ("P2", 15)):
        alone = sel.select_exchange(J[off : off + 15], kpg[lab])
        np.testing.assert_array_equal(res.per_group[lab].indices, alone.indices + off)
        assert res.per_group[lab].value == pytest.approx(alone.value, rel=1e-12)
    np.testing.assert_array_equal(res.indices, np.sort(np.concatenate([g.indices for g in res.per_group.values()])))
    assert res.value == pytest.approx(sel.subset_index(J, res.indices), rel=1e-12)
    assert res.history == ()
    # pooled selection optimises the union directly, so it is at least as good
    assert sel.select_exchange(J, 10, groups=groups, k_per_group=kpg).value >= res.value - 1e-12
    de = sel.select_de(J, 10, seed=1, maxiter=10, groups=groups, k_per_group=kpg, pooled=False)
    assert set(de.per_group) == {"P1", "P2"}
    assert np.bincount((groups[de.indices] == "P2").astype(int)).tolist() == [4, 6]


# ----------------------------------------------------------------------------------- curve and helpers


def test_index_curve() -> None:
    J = random_problem(12, n=30, p=8)
    ks, vals = sel.index_curve(J, [2, 4, 6, 8, 12, 20])
    np.testing.assert_array_equal(ks, [2, 4, 6, 8, 12, 20])
    assert vals[0] == 0.0  # 2 configurations give 4 rows < 8 parameters
    assert np.all(np.diff(vals[1:]) > 0)
    assert vals[3] == pytest.approx(sel.select_exchange(J, 8).value)
    _, rnd = sel.index_curve(J, [8, 20], method="random", seed=0)
    assert np.all(rnd <= vals[[3, 5]] + 1e-12) and np.all(rnd > 0)
    _, de = sel.index_curve(J, [8], method="de", seed=0, maxiter=5)
    assert 0 < de[0] <= vals[3] + 1e-12


def test_predicted_parameter_std() -> None:
    J = random_problem(13)
    idx = np.array([0, 3, 5, 9, 11])
    M = info(J, idx)
    np.testing.assert_allclose(
        sel.predicted_parameter_std(J, idx, sigma=0.02), 0.02 * np.sqrt(np.diag(np.linalg.inv(M))), rtol=1e-9
    )
    # a better selection predicts smaller parameter uncertainty on average
    good = sel.select_exchange(J, 5).indices
    assert np.mean(sel.predicted_parameter_std(J, good) ** 2) < np.mean(sel.predicted_parameter_std(J, idx) ** 2)


def test_undeterminable_parameter_gives_zero_not_error() -> None:
    J = random_problem(14, n=20, p=5)
    J[:, :, 2] = 0.0  # no configuration sees parameter 2
    ex = sel.select_exchange(J, 6)
    de = sel.select_de(J, 6, seed=0, maxiter=5)
    assert ex.value == 0.0 and de.value == 0.0
    assert ex.indices.size == 6 and np.unique(de.indices).size == 6
    assert np.isinf(sel.predicted_parameter_std(J, ex.indices)[2])


def test_k_equal_n_and_saturated_design() -> None:
    J = random_problem(15, n=12, p=8)
    res = sel.select_exchange(J, 12)
    np.testing.assert_array_equal(res.indices, np.arange(12))
    # k·r == p: every configuration is essential, swaps must still work (rank-2r update, no rank-r removal)
    sat = sel.select_exchange(J, 4)
    values = [sel.subset_index(J, np.array(c)) for c in itertools.combinations(range(12), 4)]
    assert sat.value >= np.quantile(values, 0.99)


# -------------------------------------------------------------------------------------------- validation


def test_validation_messages() -> None:
    J = random_problem(16, n=10, p=8)
    groups = np.repeat(["A", "B"], 5)
    cases = [
        (dict(k=11), "k=11 exceeds the number of candidate configurations N=10"),
        (dict(k=0), "k must be a positive integer, got 0"),
        (dict(k=3), "k=3 configurations give 6 rows, fewer than the 8 parameters"),
        (dict(k=5, index="O9"), "unknown observability index 'O9'; expected one of O1, O2, O3, O4, O5, O6"),
        (dict(k=5, V=-1.0), "V must be a positive finite number, got -1.0"),
        (dict(k=5, groups=groups[:4]), "groups must have shape (N,) = (10,), got (4,)"),
        (dict(k=5, k_per_group={"A": 5}), "k_per_group needs groups"),
        (dict(k=6, groups=groups, k_per_group={"A": 2, "B": 3}), "k_per_group sums to 5, expected k=6"),
        (
            dict(k=6, groups=groups, k_per_group={"A": 6}),
            "k_per_group['A']=6 exceeds the 5 configurations in group 'A'",
        ),
        (dict(k=6, groups=groups, k_per_group={"C": 6}), "k_per_group has label 'C' that is not in groups"),
        (
            dict(k=8, groups=groups, k_per_group={"A": 5, "B": 3}, pooled=False),
            "group 'B' (pooled=False): k=3 configurations give 6 rows, fewer than the 8 parameters",
        ),
    ]
    for fn in (sel.select_exchange, sel.select_de):
        for kwargs, msg in cases:
            with pytest.raises(ValueError, match=re.escape(msg)):
                fn(J, **kwargs)  # type: ignore[operator]
        with pytest.raises(ValueError, match=re.escape("J must have shape (N, r, p) with N, r, p >= 1, got (10, 8)")):
            fn(J[:, 0], 5)  # type: ignore[operator]
    with pytest.raises(
        ValueError, match=re.escape("unknown selection method 'greedy'; expected one of exchange, de, random")
    ):
        sel.index_curve(J, [5], method="greedy")
    with pytest.raises(ValueError, match=re.escape("workers must be a positive integer or -1, got 0")):
        sel.select_de(J, 5, workers=0)


@pytest.mark.parametrize("single_threaded", [False, True])
def test_blocked_gemm_matches_matmul(single_threaded: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sel.algebra, "_SINGLE_THREADED", single_threaded)  # the tests run on one BLAS thread: split too
    rng = np.random.default_rng(17)
    for m, q, n in [(3, 4, 5), (160, 160, 900), (900, 30, 30), (200, 30, 120)]:
        a, b = rng.normal(size=(m, q)), rng.normal(size=(q, n))
        np.testing.assert_allclose(sel._gemm(a, b), a @ b, rtol=1e-12, atol=1e-12)


def test_exchange_from_a_given_start_design() -> None:
    """mcs.select exchanges from the index curve's first k rounds instead of a second greedy build: the start must
    respect the group plan, and the exchange only improves on it."""
    rng = np.random.default_rng(3)
    J = rng.normal(size=(90, 2, 6))
    groups = np.repeat(["P1", "P2", "P3"], 30)
    order: list[int] = []
    sel.greedy_curve(J, [2, 4, 8], "O6", groups=groups, chosen_out=order)
    assert len(order) == 8 * 3 and len(set(order)) == 24
    start = np.asarray(order[:12])  # 4 rounds: 4 per plane
    kpg = {"P1": 4, "P2": 4, "P3": 4}
    res = sel.select_exchange(J, 12, "O6", groups=groups, k_per_group=kpg, start=start)
    assert res.value >= sel.subset_index(J, start, "O6") * (1 - 1e-12)
    assert {p: int(np.sum(groups[res.indices] == p)) for p in kpg} == kpg
    fresh = sel.select_exchange(J, 12, "O6", groups=groups, k_per_group=kpg)
    assert res.value == pytest.approx(fresh.value, rel=0.02)  # both reach (nearly) the same optimum
    with pytest.raises(ValueError, match="start must hold 12 distinct configurations that respect the group plan"):
        sel.select_exchange(J, 12, "O6", groups=groups, k_per_group=kpg, start=order[:11] + [order[0]])
    with pytest.raises(ValueError, match="respect the group plan"):
        sel.select_exchange(J, 12, "O6", groups=groups, k_per_group=kpg, start=np.arange(12))  # all in P1
