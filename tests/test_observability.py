"""Observability indices O1–O6 (paper eq. (8)), predicted parameter std and column scaling."""

from __future__ import annotations

import math
import re
import warnings

import numpy as np
import pytest

from robocal import observability as obs

# diag(1, 2, 4) as three configurations of one row each: σ = (4, 2, 1), p = 3, N = 3
DIAG = np.diag([1.0, 2.0, 4.0])
DIAG_EXPECTED = {
    "O1": 8.0 ** (1 / 3) / math.sqrt(3),  # (4·2·1)^(1/3) / √3
    "O2": 1 / 4,
    "O3": 1.0,
    "O4": 1 / 4,  # σmin² / σmax
    "O5": 1 / (1 + 1 / 2 + 1 / 4),  # 4/7
    "O6": 4 / math.sqrt(7),  # [(1/3)(1 + 1/4 + 1/16)]^(-1/2)
}


def _random_j(seed: int, m: int = 12, p: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(m, p)) * np.logspace(0, -1, p)


@pytest.mark.parametrize("name", obs.INDEX_NAMES)
def test_diag_hand_values(name: str) -> None:
    assert obs.index(DIAG, name, n_configs=3) == pytest.approx(DIAG_EXPECTED[name], rel=1e-12)


def test_all_indices_matches_index_and_hand_values() -> None:
    vals = obs.all_indices(DIAG, n_configs=3)
    assert list(vals) == list(obs.INDEX_NAMES)
    for name, v in vals.items():
        assert v == pytest.approx(DIAG_EXPECTED[name], rel=1e-12)
        assert v == obs.index(DIAG, name, 3)


def test_o6_other_v_hand_values() -> None:
    # V = 1: [(1/3)(1/1 + 1/2 + 1/4)]^(-1) = 12/7
    assert obs.index(DIAG, "O6", 3, V=1.0) == pytest.approx(12 / 7, rel=1e-12)
    # V = 4: [(1/3)(1 + 1/16 + 1/256)]^(-1/4)
    assert obs.index(DIAG, "O6", 3, V=4.0) == pytest.approx(((1 + 1 / 16 + 1 / 256) / 3) ** -0.25, rel=1e-12)
    # large V: tends to σmin·N0^(1/V), no overflow
    assert obs.index(DIAG, "O6", 3, V=400.0) == pytest.approx(3 ** (1 / 400), rel=1e-9)


def test_o6_v2_is_a_optimality_with_n0_equal_p() -> None:
    J = _random_j(0)
    p = J.shape[1]
    expected = math.sqrt(p / np.trace(np.linalg.inv(J.T @ J)))
    assert obs.index(J, "O6", n_configs=6) == pytest.approx(expected, rel=1e-10)
    # independent of the number of configurations (only O1 uses it)
    for name in ("O2", "O3", "O4", "O5", "O6"):
        assert obs.index(J, name, 1) == obs.index(J, name, 50)
    assert obs.index(J, "O1", 4) == pytest.approx(2 * obs.index(J, "O1", 16), rel=1e-12)


def test_o1_matches_determinant() -> None:
    J = _random_j(1)
    p = J.shape[1]
    expected = np.linalg.det(J.T @ J) ** (1 / (2 * p)) / math.sqrt(6)
    assert obs.index(J, "O1", 6) == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("name", obs.INDEX_NAMES)
def test_row_permutation_invariance(name: str) -> None:
    J = _random_j(2)
    perm = np.random.default_rng(3).permutation(J.shape[0])
    assert obs.index(J[perm], name, 6) == pytest.approx(obs.index(J, name, 6), rel=1e-12)


@pytest.mark.parametrize("c", [3.7, 0.01, -2.0])
def test_uniform_scaling(c: float) -> None:
    J = _random_j(4)
    base = obs.all_indices(J, 6)
    scaled = obs.all_indices(c * J, 6)
    assert scaled["O2"] == pytest.approx(base["O2"], rel=1e-12)  # scale invariant
    for name in ("O1", "O3", "O4", "O5", "O6"):  # linear in |c|
        assert scaled[name] == pytest.approx(abs(c) * base[name], rel=1e-10), name


@pytest.mark.parametrize(
    "J",
    [
        np.column_stack([np.arange(1.0, 7.0), np.arange(1.0, 7.0) * 2, np.ones(6)]),  # dependent columns
        np.column_stack([np.arange(1.0, 7.0), np.zeros(6), np.ones(6)]),  # zero column
        np.ones((2, 3)),  # fewer rows than parameters
        np.zeros((4, 3)),  # all zero
        np.zeros((0, 3)),  # no rows
    ],
)
def test_rank_deficient_gives_zero(J: np.ndarray) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vals = obs.all_indices(J, n_configs=2)
        for V in (0.5, 2.0, 7.0):
            assert obs.index(J, "O6", 2, V=V) == 0.0
    assert vals == dict.fromkeys(obs.INDEX_NAMES, 0.0)


def test_singular_values_padding_and_tolerance() -> None:
    s = obs.singular_values(np.array([[3.0, 0.0, 0.0], [0.0, 4.0, 0.0]]))
    np.testing.assert_array_equal(s, [4.0, 3.0, 0.0])
    # a numerically dependent column is zeroed, not left at ~1e-16
    J = np.column_stack([np.arange(1.0, 7.0), 3.0 * np.arange(1.0, 7.0)])
    assert obs.singular_values(J)[1] == 0.0


def test_from_singular_values_is_batched() -> None:
    s = np.array([[4.0, 2.0, 1.0], [8.0, 4.0, 2.0], [1.0, 1.0, 0.0]])
    np.testing.assert_allclose(
        obs.from_singular_values(s, "O6", 3), [4 / math.sqrt(7), 8 / math.sqrt(7), 0.0], rtol=1e-12
    )
    np.testing.assert_allclose(obs.o5(s), [4 / 7, 8 / 7, 0.0], rtol=1e-12)
    np.testing.assert_allclose(obs.o2(s), [0.25, 0.25, 0.0], rtol=1e-12)


def test_validation_messages() -> None:
    with pytest.raises(
        ValueError, match=re.escape("unknown observability index 'O7'; expected one of O1, O2, O3, O4, O5, O6")
    ):
        obs.index(DIAG, "O7", 3)
    with pytest.raises(ValueError, match=re.escape("unknown observability index 'o6'")):
        obs.index(DIAG, "o6", 3)
    with pytest.raises(ValueError, match=re.escape("J2d must have shape (m, p), got (2, 3, 3)")):
        obs.index(np.zeros((2, 3, 3)), "O6", 3)
    with pytest.raises(ValueError, match=re.escape("V must be a positive finite number, got 0.0")):
        obs.index(DIAG, "O6", 3, V=0.0)
    with pytest.raises(ValueError, match=re.escape("n_configs must be a positive integer, got 0")):
        obs.index(DIAG, "O1", 0)
    with pytest.raises(ValueError, match=re.escape("J2d must be finite")):
        obs.index(np.array([[np.nan]]), "O3", 1)


def test_predicted_std_full_rank() -> None:
    np.testing.assert_allclose(obs.predicted_std(DIAG, sigma=2.0), [2.0, 1.0, 0.5], rtol=1e-12)
    J = _random_j(5)
    expected = 0.3 * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    np.testing.assert_allclose(obs.predicted_std(J, sigma=0.3), expected, rtol=1e-10)


def test_predicted_std_marks_undetermined_parameters_inf() -> None:
    x = np.arange(1.0, 7.0)
    # columns 0 and 2 identical: neither is determined, column 1 is
    J = np.column_stack([x, np.cos(x), x])
    std = obs.predicted_std(J)
    assert np.isinf(std[0]) and np.isinf(std[2])
    assert np.isfinite(std[1]) and std[1] > 0
    # zero column: only that parameter is undetermined, the others get their exact value
    J0 = np.column_stack([x, np.zeros(6), np.cos(x)])
    std0 = obs.predicted_std(J0)
    assert np.isinf(std0[1])
    Jr = J0[:, [0, 2]]
    np.testing.assert_allclose(std0[[0, 2]], np.sqrt(np.diag(np.linalg.inv(Jr.T @ Jr))), rtol=1e-10)


def test_scale_columns() -> None:
    rng = np.random.default_rng(6)
    J = rng.normal(size=(10, 4)) * np.array([100.0, 1.0, 0.0, 1e-3])
    Js, scale = obs.scale_columns(J)
    np.testing.assert_allclose(np.linalg.norm(Js, axis=0), [1.0, 1.0, 0.0, 1.0], rtol=1e-12)
    assert scale[2] == 1.0  # zero column left alone
    np.testing.assert_allclose(Js * scale, J, rtol=1e-12)
    # a (N, r, p) stack is scaled over all rows of all configurations
    J3 = J.reshape(5, 2, 4)
    Js3, scale3 = obs.scale_columns(J3)
    np.testing.assert_allclose(scale3, scale)
    np.testing.assert_allclose(Js3.reshape(10, 4), Js)
    # column scaling (unlike a uniform scale) changes O2: it removes the effect of the parameters' units
    J_full = J[:, [0, 1, 3]]
    assert obs.index(obs.scale_columns(J_full)[0], "O2", 5) > obs.index(J_full, "O2", 5)
