"""The fast selection (robocal.selection, robocal.mcs.select) against a straightforward reference and stored results.

The production code scores additions and swaps by rank-r Woodbury updates on the entries of small matrices (see
robocal/selection/); the reference below implements the same algorithm definition the plain way — B = (M + εI)⁻¹
from an eigendecomposition of M afresh at every step, the textbook gain formula per candidate, swap gains as
differences of directly inverted information matrices — so the two share no update algebra. They must choose the
same configurations in the same order. The stored selections were computed by the code before the speed-up
(commit f0e2572) on the seeded simulated rig and on the public HSR-P workbook (skipped when it is absent).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robocal import observability as obs
from robocal import selection as sel

EPS_REL = 1e-6  # the greedy's regularisation ε = EPS_REL × the average per-configuration information
SHORT_MIN, SHORT_PER_K, TOP = 64, 4, 8  # the exchange's shortlist (≥ 64, 4·k_g per group) and swaps kept per group


def kinematic_like(seed: int, n: int, r: int, p: int) -> np.ndarray:
    """(n, r, p) column-scaled stack: smooth functions of a random pose with unequal column scales."""
    rng = np.random.default_rng(seed)
    pose = rng.uniform(-1, 1, (n, 4))
    freq = rng.normal(0, 1.5, (p, 4))
    phase = rng.uniform(0, 2 * np.pi, (r, p))
    J = np.logspace(0, -1.5, p) * np.sin(np.einsum("nk,pk->np", pose, freq)[:, None, :] + phase)
    return obs.scale_columns(J * rng.uniform(0.3, 1.0, (n, 1, 1)))[0]


# ------------------------------------------------------------------------------------------------ the reference


def _info(J: np.ndarray) -> np.ndarray:
    return np.einsum("nri,nrj->nij", J, J)


def _reg_inverse(rows: np.ndarray, eps: float, p: int) -> np.ndarray:
    """(XᵀX + εI)⁻¹ for the stacked rows X (m, p) from the SVD of X: while XᵀX is singular the greedy's gains differ
    from candidate to candidate only in their 10th digit, and eigenvalues of XᵀX would carry an error of eps·λ_max
    into the huge 1/ε part (the squared singular values carry eps²)."""
    if rows.shape[0] == 0:
        return np.eye(p) / eps
    _, s, Wt = np.linalg.svd(rows, full_matrices=True)
    lam = np.zeros(p)
    lam[: s.size] = s[:p] ** 2
    return (Wt.T / (lam + eps)) @ Wt


def _add_gain(J: np.ndarray, B: np.ndarray, crit: str) -> np.ndarray:
    """Textbook gain (n,) of adding each configuration at B = M⁻¹: tr((I + X B Xᵀ)⁻¹ X B² Xᵀ) or log det(I + X B Xᵀ)."""
    r = J.shape[1]
    G = np.eye(r) + J @ B @ J.transpose(0, 2, 1)
    if crit == "A":
        return np.trace(np.linalg.solve(G, J @ B @ B @ J.transpose(0, 2, 1)), axis1=1, axis2=2)
    sign, logdet = np.linalg.slogdet(G)
    return np.where(sign > 0, logdet, -np.inf)


def _eps(J: np.ndarray) -> float:
    n, _, p = J.shape
    return EPS_REL * float(np.sum(J * J)) / (n * p)


def ref_greedy_curve(J: np.ndarray, ks: list[int], groups: np.ndarray) -> tuple[list[int], dict[int, float]]:
    """Round-robin greedy on M + εI: each round, each group (sorted labels) adds its best configuration (A)."""
    n, r, p = J.shape
    labels, g = np.unique(groups, return_inverse=True)
    kmax = min(max(ks), int(np.bincount(g).min()))
    chosen: list[int] = []
    values = {}
    for kp in range(1, kmax + 1):
        for grp in range(labels.size):
            cand = np.array([i for i in range(n) if g[i] == grp and i not in chosen])
            B = _reg_inverse(J[chosen].reshape(-1, p), _eps(J), p)
            chosen.append(int(cand[np.argmax(_add_gain(J[cand], B, "A"))]))
        if kp in ks and kp * labels.size * r >= p:
            values[kp] = obs.index(J[chosen].reshape(-1, p), "O6", len(chosen))
    return chosen, values


def ref_greedy(J: np.ndarray, groups: np.ndarray, kpg: dict[str, int], crit: str) -> list[int]:
    """Greedy on M + εI over every group that still has places (the best configuration of all of them)."""
    n, _, p = J.shape
    left = dict(kpg)
    chosen: list[int] = []
    for _ in range(sum(kpg.values())):
        ok = np.array([i not in chosen and left.get(groups[i], 0) > 0 for i in range(n)])
        gain = np.where(ok, _add_gain(J, _reg_inverse(J[chosen].reshape(-1, p), _eps(J), p), crit), -np.inf)
        c = int(np.argmax(gain))
        chosen.append(c)
        left[groups[c]] -= 1
    return chosen


def _positive_definite(M: np.ndarray) -> bool:
    """The exchange's test of a design: Cholesky succeeds with diag(L) above sqrt(10·p·eps)·max diag(L)."""
    try:
        d = np.diag(np.linalg.cholesky(M))
    except np.linalg.LinAlgError:
        return False
    return bool(d.min() > math.sqrt(10.0 * M.shape[0] * np.finfo(float).eps) * d.max())


def _value(M: np.ndarray, crit: str) -> float:
    return float(np.trace(np.linalg.inv(M))) if crit == "A" else -float(np.linalg.slogdet(M)[1])


def ref_exchange(J: np.ndarray, groups: np.ndarray, kpg: dict[str, int], start: list[int], crit: str) -> list[int]:
    """Fedorov exchange as robocal.selection defines it, every swap scored by inverting M − A_j + A_c directly:
    per group the TOP best (chosen, shortlisted) swaps, the best that keeps M positive definite and improves by more
    than 1e-10·|value| is made; when none does, the shortlist (per group the max(64, 4·k_g) unchosen candidates that
    add most, added to the old one) is rebuilt, and the exchange ends when it comes out the same."""
    n, _, p = J.shape
    A = _info(J)
    labels = [lab for lab in dict.fromkeys(groups.tolist()) if kpg.get(lab, 0) > 0]
    in_set = np.zeros(n, dtype=bool)
    in_set[start] = True
    M = A[in_set].sum(axis=0)
    cur = _value(M, crit)

    def shortlist(base: np.ndarray) -> np.ndarray:
        Mi = np.linalg.inv(M)
        if crit == "A":
            gain = np.trace(Mi) - np.trace(np.linalg.inv(M[None] + A), axis1=1, axis2=2)
        else:
            gain = np.linalg.slogdet(M[None] + A)[1] - np.linalg.slogdet(M)[1]
        keep = base.copy()
        for lab in labels:
            cand = np.flatnonzero((groups == lab) & ~in_set)
            size = min(cand.size, max(SHORT_MIN, SHORT_PER_K * kpg[lab]))
            keep[cand[np.argsort(-gain[cand], kind="stable")[:size]]] = True
        return keep & ~in_set

    short = shortlist(np.zeros(n, dtype=bool))
    while True:
        ranked = []
        for lab in labels:
            S = np.flatnonzero(in_set & (groups == lab))
            C = np.flatnonzero(short & (groups == lab))
            Mn = M[None, None] - A[S][:, None] + A[C][None, :]  # (|S|, |C|, p, p)
            if crit == "A":
                gain = cur - np.trace(np.linalg.inv(Mn), axis1=2, axis2=3)
            else:
                sign, logdet = np.linalg.slogdet(Mn)
                gain = np.where(sign > 0, logdet + cur, -np.inf)
            flat = gain.reshape(-1)
            order = np.lexsort((np.arange(flat.size), -flat))[:TOP]  # largest first, ties by position
            ranked += [(float(flat[f]), int(S[f // C.size]), int(C[f % C.size])) for f in order]
        ranked.sort(key=lambda t: -t[0])
        tol = 1e-10 * max(abs(cur), 1.0)
        made = False
        for g_val, out, inn in ranked[:TOP]:
            if not g_val > tol:
                break
            M_new = M - A[out] + A[inn]
            if _positive_definite(M_new) and _value(M_new, crit) < cur - tol:
                in_set[out], in_set[inn] = False, True
                short[inn], short[out] = False, True
                M, cur, made = M_new, _value(M_new, crit), True
                break
        if made:
            continue
        fresh = shortlist(short)
        if np.array_equal(fresh, short):
            return sorted(np.flatnonzero(in_set).tolist())
        short = fresh


# ------------------------------------------------------------------------------------------- against the reference

KPG = {"P1": 6, "P2": 6, "P3": 6}


def grouped_problem(seed: int, r: int) -> tuple[np.ndarray, np.ndarray]:
    """270 configurations in three interleaved groups of 90, p = 10: with 6 per group, 84 candidates per group are
    left for the swaps — more than the shortlist's 64, so the shortlist and its rebuilding are exercised."""
    J = kinematic_like(seed, 270, r, 10)
    groups = np.random.default_rng(seed).permutation(np.repeat(np.array(["P1", "P2", "P3"]), 90))
    return J, groups


@pytest.mark.parametrize("r", [1, 2])
def test_greedy_curve_builds_the_reference_design(r: int) -> None:
    J, groups = grouped_problem(40 + r, r)
    ks = [2, 3, 5, 8, 12]
    order: list[int] = []
    k_out, vals = sel.greedy_curve(J, ks, "O6", groups=groups, chosen_out=order)
    ref_order, ref_vals = ref_greedy_curve(J, ks, groups)
    assert order == ref_order
    assert k_out.tolist() == ks
    np.testing.assert_allclose(vals, [ref_vals.get(k, 0.0) for k in ks], rtol=1e-10)
    assert vals[-1] > 0


@pytest.mark.parametrize("index", ["O6", "O1"])
@pytest.mark.parametrize("r", [1, 2])
def test_exchange_chooses_the_reference_design(r: int, index: str) -> None:
    """Greedy + exchange (what calibrate() runs) and the exchange from the curve's greedy start (the wizard) choose
    exactly the configurations of the reference."""
    J, groups = grouped_problem(50 + r, r)
    crit = "A" if index == "O6" else "D"
    res = sel.select_exchange(J, 18, index, groups=groups, k_per_group=KPG)
    ref = ref_exchange(J, groups, KPG, ref_greedy(J, groups, KPG, crit), crit)
    assert res.indices.tolist() == ref
    assert res.value == pytest.approx(obs.index(J[ref].reshape(-1, 10), index, 18), rel=1e-12)
    assert len(res.history) >= 3  # swaps were made: the test follows the exchange, not just the greedy
    if index == "O6":
        order: list[int] = []
        sel.greedy_curve(J, [6], "O6", groups=groups, chosen_out=order)
        from_curve = sel.select_exchange(J, 18, index, groups=groups, k_per_group=KPG, start=order)
        assert from_curve.indices.tolist() == ref_exchange(J, groups, KPG, ref_greedy_curve(J, [6], groups)[0], crit)


def test_greedy_build_is_the_reference_where_the_plain_update_drifted() -> None:
    """A case where the greedy build before the speed-up (X·B carried by the rank-r update from B = I/ε through the
    whole build) left the reference at step 27 of 90: its error from the singular phase (~1e-6 of the gains'
    spread) swapped two near-equal candidates. B inverted afresh once M is well determined follows the reference."""
    n, p = 240, 13
    J = kinematic_like(70, n, 2, p)
    groups = np.random.default_rng(70).permutation(np.repeat(np.array(["P1", "P2", "P3"]), n // 3))
    kpg = {"P1": 30, "P2": 30, "P3": 30}
    prep = sel._prepare(J, 90, "O1", groups, kpg, 2.0, True)
    chosen, _ = sel._greedy(prep, "D", _eps(J))
    assert chosen.tolist() == ref_greedy(J, groups, kpg, "D")


def test_swap_gains_of_the_entry_algebra_equal_the_batched_algebra() -> None:
    """For r ≤ 2 the swap gains come from whitened entries (_swap_gains_small); the general batched r×r algebra
    (used for r > 2) gives the same gains."""
    for r in (1, 2):
        J, _ = grouped_problem(60 + r, r)
        S = np.arange(0, 270, 15)
        C = np.setdiff1d(np.arange(270), S)
        M = _info(J[S]).sum(axis=0)
        B = np.linalg.inv(M)
        for crit in ("A", "D"):
            small = sel._swap_gains(J, B, S, C, crit)
            J3 = np.concatenate([J, np.zeros((270, 3 - r, 10))], axis=1)  # zero rows: the same gains, r = 3 path
            general = sel._swap_gains(J3, B, S, C, crit)
            ok = np.isfinite(general)
            np.testing.assert_array_equal(ok, np.isfinite(small))
            scale = np.max(np.abs(general[ok]))
            np.testing.assert_allclose(small[ok], general[ok], rtol=1e-9, atol=1e-12 * scale)


def test_top_is_largest_first_with_ties_in_position_order() -> None:
    v = np.array([0.5, 2.0, -np.inf, 2.0, 1.0, 2.0, 0.5])
    assert sel._top(v, 4).tolist() == [1, 3, 5, 4]
    assert sel._top(v, 6).tolist() == [1, 3, 5, 4, 0, 6]
    assert sel._top(v, 20).tolist() == [1, 3, 5, 4, 0, 6, 2]


def test_gemm_is_not_split_when_blas_runs_one_thread() -> None:
    assert sel._blas_single_threaded({"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "4"})
    assert not sel._blas_single_threaded({"OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "1"})
    assert sel._blas_single_threaded({"OMP_NUM_THREADS": " 1 "})
    assert not sel._blas_single_threaded({"OPENBLAS_NUM_THREADS": "4"})


# ----------------------------------------------------------------------------------- stored, before the speed-up
# computed by robocal.mcs.select / robocal.selection at commit f0e2572 (before the speed-up)

SIM_STORED = {
    "app_indices": [
        5, 15, 23, 32, 37, 44, 57, 72, 73, 87, 88, 98, 104, 113, 123, 125, 154, 157, 158, 168, 172, 183, 195, 198,
        204, 206, 218, 219, 224, 240, 248, 259, 269, 277, 283, 296,
    ],
    "app_value": 0.0018259608352802124,
    "app_curve": [0.0, 0.0, 0.0008315613809209827, 0.0018259608352802124, 0.0021563129815875648, 0.0025429840949372463],
    "order": [
        40, 168, 205, 11, 191, 218, 96, 171, 212, 47, 158, 270, 18, 135, 245, 34, 164, 278, 68, 185, 267, 65, 106,
        252, 23, 177, 200, 22, 119, 289, 36, 194, 213, 56, 122, 234, 31, 110, 286, 86, 128, 242, 97, 116, 229, 9,
        150, 197, 71, 173, 266, 57, 179, 202, 55, 102, 258, 69, 136, 287, 62, 131, 198, 80, 153, 290, 14, 98, 262,
        5, 178, 254,
    ],
    "r2_O6": ([
        8, 31, 36, 47, 55, 56, 57, 62, 64, 71, 96, 97, 102, 104, 110, 122, 128, 137, 150, 164, 179, 185, 187, 191,
        197, 202, 212, 225, 245, 252, 258, 266, 267, 278, 286, 289,
    ], 0.0018627152707130243),
    "r2_O1": ([
        8, 14, 16, 17, 31, 35, 40, 48, 51, 56, 69, 89, 98, 105, 117, 121, 122, 128, 138, 147, 168, 171, 179, 191,
        205, 212, 213, 224, 225, 230, 245, 252, 254, 265, 266, 278,
    ], 0.006156442932722942),
    "r1_O6": ([
        7, 8, 10, 11, 16, 27, 30, 32, 35, 43, 50, 52, 56, 61, 69, 72, 74, 89, 93, 95, 98, 104, 105, 119, 123, 128,
        130, 135, 136, 137, 138, 141, 151, 157, 161, 168, 171, 173, 179, 185, 196, 210, 212, 221, 223, 224, 225,
        230, 237, 245, 247, 252, 258, 263, 266, 267, 275, 278, 283, 286,
    ], 0.0001696211187526872),
    "r1_O1": ([
        7, 8, 10, 11, 16, 17, 31, 32, 35, 36, 40, 43, 51, 52, 56, 69, 72, 74, 89, 93, 98, 104, 105, 117, 121, 123,
        124, 128, 138, 147, 157, 168, 171, 173, 177, 179, 180, 185, 187, 191, 205, 212, 213, 221, 225, 230, 234,
        245, 247, 252, 254, 263, 265, 266, 267, 270, 278, 279, 286, 291,
    ], 0.0007073544775808051),
}
SIM_GLITCHES = [9, 86, 112, 128, 208, 211, 256]


HSRP_STORED = {
    "indices": [
        26, 27, 28, 33, 34, 35, 36, 37, 38, 39, 40, 41, 44, 70, 71, 72, 73, 74, 75, 76, 77, 78, 79, 80, 81, 82, 86, 87,
        88, 89, 90, 91, 92, 93, 138, 156, 172, 414, 517, 518, 519, 520, 563, 566, 567, 568, 569, 570, 571, 572, 573,
        574, 575, 576, 577, 578, 579, 580, 581, 582, 583, 584, 585, 586, 587, 588, 612, 613, 659, 660, 661, 667, 668,
        700, 704, 705, 706, 707, 721, 743, 744, 745, 746, 772, 773, 774, 775, 776, 777, 782, 783, 784, 785, 786, 787,
        788, 789, 790, 796, 797, 798, 805, 806, 807, 808, 840, 841, 842, 862, 863, 864, 865, 872, 882, 883, 896, 906,
        913, 952, 968, 1026, 1034, 1035, 1036, 1037, 1044, 1045, 1053, 1054, 1055, 1080, 1087, 1088, 1089, 1095, 1096,
        1097, 1098, 1099, 1100, 1101, 1103, 1105, 1157, 1185, 1196, 1197, 1198, 1199, 1204, 1233, 1258, 1259, 1273,
        1300, 1301, 1302, 1303, 1304, 1305, 1306, 1327, 1341, 1342, 1349, 1350, 1351, 1352, 1353, 1367, 1368, 1369,
        1374, 1375, 1376, 1384, 1385, 1404, 1407, 1408, 1409, 1416, 1417, 1418, 1419, 1441, 1453, 1454, 1465, 1467,
        1503, 1539, 1540, 1541, 1542, 1562, 1570, 1571, 1572, 1584, 1636, 1637, 1674, 1678, 1679, 1680, 1681, 1682,
        1683, 1687, 1698, 1710, 1711, 1712, 1713, 1722, 1727, 1728, 1729, 1735, 1736, 1754, 1777, 1778, 1779, 1780,
        1781, 1807, 1808, 1831, 1832, 1833, 1848, 1936, 1937, 1948, 1949, 1951, 1952, 1959, 1960, 1962, 1963, 1964,
        1971, 1972, 1976, 1984, 1990, 1991, 1992, 1993, 1996, 2002, 2003, 2009, 2010, 2015, 2016, 2017, 2021, 2022,
        2023, 2024, 2027, 2048, 2049, 2050, 2051, 2054, 2055, 2056, 2057, 2058, 2059, 2060, 2061, 2080, 2137, 2172,
        2173, 2210, 2215, 2216, 2228, 2257, 2258, 2259, 2262, 2263, 2282, 2283, 2284, 2285, 2289, 2290, 2291, 2317,
        2329, 2330,
    ],
    "value": 0.01327675456961662,
    "curve": [0.0, 0.0024079231587554348, 0.004741459579966834, 0.006944000172501959, 0.009793117823252515, 0.01327675456961662, 0.015303696608047989, 0.0168421314592477],
    "glitches": [0, 1, 2, 3, 4, 5, 498, 823, 1071, 1264, 1641, 1676, 1775, 1839, 2268, 2311, 2337],
}


@pytest.fixture()
def unaccelerated_noise_settle(monkeypatch: pytest.MonkeyPatch) -> None:
    """The stored selections were made on Jacobians at set-up fits whose noise model was settled by the plain
    fixed-point iteration; the extrapolated one (robocal.noise.SQUAREM_MAX_STEP) ends closer to the fixed point,
    which moves the index values in their 4th digit (the same rows are chosen). These tests are about the selection,
    so they keep its input as it was."""
    import robocal.noise

    monkeypatch.setattr(robocal.noise, "SQUAREM_MAX_STEP", 1.0)


@pytest.mark.usefixtures("unaccelerated_noise_settle")
def test_simulated_rig_selections_are_those_before_the_speed_up() -> None:
    """The wizard's path (mcs.select with the curve: round-robin greedy start, then the exchange) and calibrate()'s
    (greedy build + exchange), O6 and O1, two rows per configuration and the cable row alone."""
    from robocal.mcs import select
    from robocal.problem import ProblemConfig
    from robocal.sim import make_rig

    rig = make_rig(seed=7, glitch_rate=0.02, tilt_deg=0)  # the reference was recorded on an untilted rig
    ds, _ = rig.dataset(100, seed=2)
    ks = [2, 4, 8, 12, 18, 24]
    # the reference was recorded on the standard DH model (no Hayati tilt)
    s = select(ds, rig.nominal, ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005, tilts=False), "identifiable", 12,
               curve_k=ks)
    assert s.J.shape == (293, 2, 41) and s.glitches.tolist() == SIM_GLITCHES
    assert s.indices.tolist() == SIM_STORED["app_indices"]
    assert s.result.value == pytest.approx(SIM_STORED["app_value"], rel=1e-9)
    assert s.curve is not None and s.curve[1] == pytest.approx(SIM_STORED["app_curve"], rel=1e-9)
    groups = ds.plane[s.pool].astype(str)
    order: list[int] = []
    sel.greedy_curve(s.J, ks, "O6", groups=groups, chosen_out=order)
    assert order == SIM_STORED["order"]
    for rows, J in (("r2", s.J), ("r1", s.J[:, :1])):
        kpg = {pl: (20 if rows == "r1" else 12) for pl in s.k_per_plane}
        for index in ("O6", "O1"):
            res = sel.select_exchange(J, sum(kpg.values()), index, groups=groups, k_per_group=kpg)
            indices, value = SIM_STORED[f"{rows}_{index}"]
            assert res.indices.tolist() == indices, f"{rows} {index}"
            assert res.value == pytest.approx(value, rel=1e-9)


@pytest.mark.hsrp
@pytest.mark.usefixtures("unaccelerated_noise_settle")
def test_hsrp_selection_is_the_one_before_the_speed_up(hsrp_path: Path) -> None:
    """MCS 100 per plane on the whole HSR-P workbook (Jacobian at its set-up fit, nominal kinematics) with the
    wizard's curve: the same 300 rows, index and curve as before the speed-up."""
    from robocal.io import load_dataset
    from robocal.kinematics import PRESETS
    from robocal.mcs import select
    from robocal.problem import ProblemConfig

    ds = load_dataset(hsrp_path)
    s = select(ds, PRESETS["HSR-JR680"], ProblemConfig(anchor="per-plane", sigma_L_mm=0.02, sigma_D_mm=0.005),
               "nominal", 100, curve_k=[2, 4, 10, 21, 46, 100, 150, 200])
    assert s.glitches.tolist() == HSRP_STORED["glitches"]
    assert s.indices.tolist() == HSRP_STORED["indices"]
    assert s.result.value == pytest.approx(HSRP_STORED["value"], rel=1e-9)
    assert s.curve is not None and s.curve[1] == pytest.approx(HSRP_STORED["curve"], rel=1e-9)
