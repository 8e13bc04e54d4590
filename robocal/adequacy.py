"""Model adequacy: does the calibrated model explain each residual block (cable, dial, tracker) within its noise?

For each data block b of a fitted :class:`~robocal.problem.CalibrationProblem` (rows whitened by its noise model,
the readings the fit left out and the gross glitches beyond :data:`~robocal.metrics.GLITCH_SIGMA` robust σ not
counted), two checks, on the training fit and on the held-out rows predicted by it:

- **χ² of the noise model**: on the training fit χ² = Σ zᵢ² against its redundancy r_b = Σ (1 − hᵢ) (h: the
  whitened hat diagonal, priors included); on the held-out rows zᵢ = rᵢ / (σᵢ √(1 + hᵢ)) (hᵢ = jᵢᵀ N⁻¹ jᵢ, the
  prediction's own variance) against their count. The noise levels are variance components estimated on the same
  fit, so the training χ² is close to r_b by construction wherever a level is above its stated floor: it shows the
  levels settled; the held-out χ² shows they predict new readings.
- **Structure** (the check a model error fails even when the estimated noise absorbed its size): a model error is
  a smooth function of the pose, noise is drawn anew at every pose, so a residual is correlated with the residuals
  at the nearest poses only under a model error. Poses are compared in joint space with each joint scaled by how
  far one degree of it moves the TCP (:func:`pose_metric`, mm/deg: q6 without a tool offset does not count).
  Training: S = Σᵢ Σ_{j ∈ nn(i)} zᵢ zⱼ over the :data:`NEIGHBOURS` nearest poses, Var S = v²·Σ(A∘A + A∘Aᵀ) under
  independence (A the neighbour matrix, v = mean z²); held-out: each held-out residual against the training
  residuals at its nearest training poses, Var S = n·k·v_test·v_train. ρ = S / (n k v) is the share of the
  residual variance nearby poses share (≈ 0 when explained); p-value one-sided, normal. At most
  :data:`MAX_STRUCTURE_SAMPLES` rows per block (a seeded subsample above).

A block is **not explained** when the smallest of its three p-values — training χ², held-out χ², and the structure
check with the training and held-out sums pooled (uncorrelated under independence) — Bonferroni-corrected over the
checks made, is below ``level`` (default :data:`LEVEL`); otherwise explained. (The per-part ρ and p-values are
reported as well.) With the block's verdict goes the model error it shows, e_b = √(max(ρ, 0)) · RMS (mm per
reading, the held-out part where there is one): the part of the residual that nearby poses share.

**Widening rule** (:func:`widened_accuracy`): where a block is not explained, the predicted TCP accuracy is no
longer the covariance alone, for two reasons, both measured on the residuals:

1. the covariance counts every reading as independent, but readings at nearby poses share the model error: the fit
   rests on fewer independent readings than it counts. Kish's design effect d = 1 + Σₖ ρₖ (ρₖ the correlation of a
   training residual with its k-th nearest one, summed over the ranks before it falls to 0; :func:`design_effect`)
   is that factor, and the covariance part is scaled by d (times the held-out χ²/n where that is above 1);
2. the model error itself: a reading sees the TCP error along one direction, so a reading-level model error e
   (mm) stands for a TCP error √3·e (3D) that no parameter holds.

Predicted 1σ RMS = √(d·s·covariance² + 3·e²), with d the largest design effect and e the largest model error of
the blocks not explained, s = max(1, held-out χ²/n) of that block. The covariance-only figures are kept in
``accuracy.covariance_only``. Measured (benchmarks/bench_accuracy.py --adequacy-only --tracker, 10 seeds,
realized / predicted pooled, covariance alone → widened): a gear error no DH parameter holds 3.04 → 1.36, with
tracker points 9.8 → 0.98; a joint-3 tilt of 0.2–0.4° with tracker points 13.3 → 1.13, with cable and dial alone
11.6 → 6.4 (the tilt's error lies mostly where those readings do not look: widening can only scale what they
show); no block flagged on a correct rig (0 of 50 verdicts). A model error too small for the checks (half that
gear error: 2 of 10 seeds flagged) is not widened: the covariance stays optimistic there.

numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .metrics import GLITCH_SIGMA, chi2_sf
from .noise import robust_mask
from .problem import CalibrationProblem

FloatArray = NDArray[np.float64]

LEVEL = 0.01  # a block is "not explained" when its Bonferroni-corrected p-value is below this
BLOCKS = (("cable", "cable"), ("plane", "dial"), ("point", "tracker"))  # problem block → what a user calls it
MAX_STRUCTURE_SAMPLES = 3000  # nearest neighbours among at most this many samples (a seeded subsample above)
NEIGHBOURS = 10  # each residual against those at its 10 nearest poses
MAX_RANK = 200  # the design effect sums the correlation over at most this many nearest poses
EXPLAINED, NOT_EXPLAINED = "explained", "not explained"


@dataclass(frozen=True)
class PartCheck:
    """One block on one part (training fit or held-out rows): RMS (mm per reading), what the noise model expects,
    the redundancy, χ² and its p-value, the nearest-pose correlation ρ with its p-value."""

    rows: int
    rms_mm: float
    expected_rms_mm: float
    redundancy: float
    chi2: float
    chi2_p: float
    rho: float
    rho_p: float

    def to_dict(self) -> dict[str, Any]:
        return {"rows": self.rows, "rms_mm": self.rms_mm, "expected_rms_mm": self.expected_rms_mm,
                "redundancy": self.redundancy, "chi2": self.chi2, "chi2_p": _num(self.chi2_p),
                "nearest_pose_correlation": _num(self.rho), "nearest_pose_p": _num(self.rho_p)}


@dataclass(frozen=True)
class BlockCheck:
    """A residual block's verdict: the checks on the training fit and on the held-out rows (None: no such rows)."""

    block: str  # problem block name: cable | plane | point
    label: str  # cable | dial | tracker
    train: PartCheck
    test: PartCheck | None
    p_value: float
    verdict: str
    model_error_mm: float
    design_effect: float = 1.0

    @property
    def explained(self) -> bool:
        return self.verdict == EXPLAINED

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "train": self.train.to_dict(),
                "test": self.test.to_dict() if self.test is not None else None, "p_value": _num(self.p_value),
                "verdict": self.verdict, "model_error_mm": self.model_error_mm,
                "design_effect": self.design_effect}


def _num(v: float) -> float | None:
    """A number for RESULT.json: None for NaN (a check that could not be made)."""
    return None if v != v else float(v)


def _normal_sf(z: float) -> float:
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def _nearest(q_from: FloatArray, q_to: FloatArray, k: int, same: bool) -> NDArray[np.int64]:
    """Indices (N, k) into ``q_to`` (M, d) of the ``k`` nearest poses of every pose in ``q_from`` (N, d); with
    ``same`` the two are one set and a pose is not its own neighbour. Chunked: (512, M) distances at a time."""
    k = min(k, q_to.shape[0] - (1 if same else 0))
    out = np.empty((q_from.shape[0], k), dtype=np.int64)
    sq_to = np.sum(q_to**2, axis=1)
    for s in range(0, q_from.shape[0], 512):
        a = q_from[s:s + 512]
        d = np.sum(a**2, axis=1)[:, None] + sq_to[None, :] - 2.0 * a @ q_to.T
        if same:
            d[np.arange(a.shape[0]), np.arange(s, s + a.shape[0])] = np.inf
        out[s:s + 512] = np.argpartition(d, k - 1, axis=1)[:, :k] if k < d.shape[1] else np.argsort(d, axis=1)[:, :k]
    return out


def _structure_train(z: FloatArray, kept: NDArray[np.bool_], nn: NDArray[np.int64]) -> tuple[float, float, float,
                                                                                            float]:
    """(ρ, one-sided p, S, Var S) of the correlation of residuals z (n, c) (c readings per sample: 1, or the
    tracker's 3 coordinates, each compared with the same coordinate) with those at the nearest poses ``nn`` (n, k),
    counting only samples ``kept`` (n,). S = Σᵢ Σ_{j ∈ nn(i)} zᵢ·zⱼ; under independence with variance v,
    Var S = c·v²·Σ (A∘A + A∘Aᵀ) (A the neighbour matrix of the kept pairs: a mutual pair counts twice)."""
    n, c = z.shape
    valid = kept[:, None] & kept[nn]
    if int(kept.sum()) < NEIGHBOURS + 2 or not valid.any():
        return float("nan"), float("nan"), 0.0, 0.0
    S = float(np.sum(valid * np.sum(z[:, None, :] * z[nn], axis=2)))
    v = float(np.sum(z**2) / (c * kept.sum()))
    mutual = valid & np.any(nn[nn] == np.arange(n)[:, None, None], axis=2)  # i is among j's neighbours too
    w2 = float(valid.sum() + mutual.sum())
    if v <= 0:
        return float("nan"), float("nan"), 0.0, 0.0
    return S / (float(valid.sum()) * c * v), _normal_sf(S / (math.sqrt(c * w2) * v)), S, c * w2 * v**2


def _structure_test(z_test: FloatArray, kept_test: NDArray[np.bool_], z_train: FloatArray,
                    kept_train: NDArray[np.bool_], nn: NDArray[np.int64]) -> tuple[float, float, float, float]:
    """(ρ, one-sided p, S, Var S) of each held-out residual (m, c) against the training residuals at its nearest
    training poses ``nn`` (m, k): Var S = c·v_test·v_train·(pairs) under independence."""
    c = z_test.shape[1]
    valid = kept_test[:, None] & kept_train[nn]
    if int(kept_test.sum()) < 3 or int(kept_train.sum()) < NEIGHBOURS + 2 or not valid.any():
        return float("nan"), float("nan"), 0.0, 0.0
    S = float(np.sum(valid * np.sum(z_test[:, None, :] * z_train[nn], axis=2)))
    v_t = float(np.sum(z_test**2) / (c * kept_test.sum()))
    v_r = float(np.sum(z_train**2) / (c * kept_train.sum()))
    if v_t <= 0 or v_r <= 0:
        return float("nan"), float("nan"), 0.0, 0.0
    var = float(valid.sum()) * c * v_t * v_r
    return S / (float(valid.sum()) * c * math.sqrt(v_t * v_r)), _normal_sf(S / math.sqrt(var)), S, var


def ranked_neighbours(q: FloatArray, max_rank: int = MAX_RANK) -> NDArray[np.int64]:
    """The ``max_rank`` nearest poses of every pose in q (n, d), nearest first (n, k)."""
    nn = _nearest(q, q, min(max_rank, q.shape[0] - 1), same=True)
    d = np.sum((q[:, None, :] - q[nn]) ** 2, axis=2)
    return np.asarray(np.take_along_axis(nn, np.argsort(d, axis=1), axis=1), dtype=np.int64)


def design_effect(z: FloatArray, kept: NDArray[np.bool_], ranked: NDArray[np.int64], window: int = 10) -> float:
    """Kish's design effect of residuals z (n, c) correlated over the poses: 1 + Σₖ ρₖ, ρₖ the correlation of a
    residual with the same reading at its k-th nearest pose (``ranked`` (n, K), :func:`ranked_neighbours`; kept
    samples only), summed over the ranks before the correlation (averaged over ``window`` ranks) first falls to 0 —
    how many times fewer independent readings the fit rests on than it counts."""
    n, c = z.shape
    if ranked.shape[1] < window or int(kept.sum()) < window + 2:
        return 1.0
    valid = kept[:, None] & kept[ranked]
    v = float(np.sum(z**2) / (c * kept.sum()))
    if v <= 0:
        return 1.0
    prod = np.sum(z[:, None, :] * z[ranked], axis=2) * valid
    rho = np.sum(prod, axis=0) / (np.maximum(np.sum(valid, axis=0), 1) * c * v)  # (K,) by rank
    smooth = np.convolve(rho, np.ones(window) / window, mode="valid")
    stop = int(np.argmax(smooth <= 0.0)) if np.any(smooth <= 0.0) else smooth.size
    return float(max(1.0, 1.0 + np.sum(rho[:stop])))


def pose_metric(prob: CalibrationProblem) -> FloatArray:
    """Per-joint scale (6,) mm/deg: the RMS TCP displacement of one degree of each joint over the samples, so that
    a joint that does not move the TCP (q6 without a tool offset) does not separate poses."""
    from .kinematics import DH_THETA, fk_jacobian

    Jp = fk_jacobian(prob.robot, prob.data.q_deg)[2][:, :, DH_THETA]  # (N, 3, 6) mm/deg
    return np.asarray(np.sqrt(np.mean(np.sum(Jp**2, axis=1), axis=0)), dtype=float)


def _marginal_sigma(prob: CalibrationProblem, block: str) -> FloatArray:
    """σ (mm) of each raw reading of the block under the noise model (the cable's marginal, not conditional, σ)."""
    sl = prob.blocks[block]
    if block == "cable":
        vc, _, _ = prob.joint_variance(prob.noise[2])
        return np.asarray(np.sqrt(prob.noise[0] ** 2 + vc), dtype=float)
    return np.asarray(prob.row_sigma[sl], dtype=float)


def _samples(prob: CalibrationProblem, block: str, keep: NDArray[np.bool_]
             ) -> tuple[NDArray[np.bool_], NDArray[np.int64], NDArray[np.bool_], int]:
    """The rows of a data block to count (a tracker sample only with all three coordinates kept), the samples the
    block's rows belong to (indices into the data), which of them are kept, and the readings per sample (1 or 3)."""
    if block == "point":
        ks = np.asarray(keep.reshape(-1, 3).all(axis=1), dtype=bool)
        return np.repeat(ks, 3), np.asarray(prob.point_idx, dtype=np.int64), ks, 3
    return keep, np.arange(prob.n_samples), keep, 1


def _subsample(n: int, seed: int = 0) -> NDArray[np.int64]:
    if n <= MAX_STRUCTURE_SAMPLES:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, MAX_STRUCTURE_SAMPLES, replace=False))


def check_blocks(prob: CalibrationProblem, x: FloatArray, held: CalibrationProblem | None = None,
                 y: FloatArray | None = None, level: float = LEVEL) -> tuple[BlockCheck, ...]:
    """The adequacy of every data block of the fit (``prob`` at ``x``) and, with ``held`` at ``y``
    (:meth:`CalibrationProblem.for_data` of the held-out samples), of its prediction of the held-out rows."""
    m = prob.data_rows
    unit = prob.with_row_weights(np.ones(m)) if np.any(prob.row_weight != 1.0) else prob
    r, J = unit.residual_and_jacobian(x)
    raw = unit.raw_residual_and_jacobian(x)[0]
    keep = (prob.effective_weight > 0) & robust_mask(unit, r[:m], GLITCH_SIGMA)
    rows_used = np.concatenate([keep, np.ones(J.shape[0] - m, dtype=bool)])  # the priors always count
    Jf = J[:, prob.free] * rows_used[:, None]
    Ninv = np.linalg.pinv(Jf.T @ Jf, hermitian=True)
    h = np.einsum("ij,jk,ik->i", Jf[:m], Ninv, Jf[:m])
    scale = pose_metric(prob)
    Q = prob.data.q_deg * scale
    Qt = held.data.q_deg * scale if held is not None else Q
    cache: dict[tuple[str, bool], NDArray[np.int64]] = {}
    ranks: dict[tuple[str, bool], NDArray[np.int64]] = {}

    def nearest(key: tuple[str, bool], a: FloatArray, b: FloatArray, same: bool) -> NDArray[np.int64]:
        """The neighbours of one pose set in another, computed once (the cable and dial blocks share the poses)."""
        if key not in cache:
            cache[key] = _nearest(a, b, NEIGHBOURS, same)
        return cache[key]

    rt = Jt = rawt = None
    keep_t = None
    if held is not None and y is not None:
        rt, Jt_all = held.residual_and_jacobian(y)
        rawt = held.raw_residual_and_jacobian(y)[0]
        if held.names == prob.names:
            Jt = Jt_all[:, prob.free]
        keep_t = robust_mask(held, rt[: held.data_rows], GLITCH_SIGMA) & (held.effective_weight > 0)
    out = []
    for block, label in BLOCKS:
        sl = prob.blocks.get(block)
        if sl is None or sl.stop <= sl.start:
            continue
        k, idx, ks, c = _samples(prob, block, keep[sl])
        if ks.sum() < 3:
            continue
        z, e, hb = r[sl][k], raw[sl][k], h[sl][k]
        sig = _marginal_sigma(prob, block)[k]
        red = float(np.sum(1.0 - hb))
        chi = float(np.sum(z**2))
        sub = _subsample(idx.size)
        zs = (r[sl].reshape(-1, c) * ks[:, None])[sub]  # (samples, readings per sample), 0 where not kept
        qz = Q[idx[sub]]
        key = ("ranked", block == "point")
        if key not in ranks:  # nearest first: the first NEIGHBOURS for the check, all for the design effect
            ranks[key] = ranked_neighbours(qz)
        nn = ranks[key][:, :NEIGHBOURS]
        rho, rho_p, S_all, V_all = _structure_train(zs, ks[sub], nn)
        train = PartCheck(int(k.sum()), float(np.sqrt(np.mean(e**2))), float(np.sqrt(np.mean(sig**2 * (1.0 - hb)))),
                          red, chi, chi2_sf(chi, red), rho, rho_p)
        test: PartCheck | None = None
        slt = held.blocks.get(block) if held is not None else None
        if held is not None and slt is not None and rt is not None and rawt is not None and keep_t is not None:
            kt, idx_t, kst, _ = _samples(held, block, keep_t[slt])
            if kst.sum() >= 3:
                zt, et = rt[slt][kt], rawt[slt][kt]
                ht = np.einsum("ij,jk,ik->i", Jt[slt][kt], Ninv, Jt[slt][kt]) if Jt is not None else np.zeros(zt.size)
                zt = zt / np.sqrt(1.0 + ht)
                sigt = _marginal_sigma(held, block)[kt]
                chit = float(np.sum(zt**2))
                zts = np.zeros(kst.size * c)
                zts[kt] = zt
                subt = _subsample(idx_t.size, 1)
                zts = zts.reshape(-1, c)[subt]
                qt = Qt[idx_t[subt]]
                nn_t = nearest(("test", block == "point"), qt, qz, False)
                rho_t, rho_tp, S_t, V_t = _structure_test(zts, kst[subt], zs, ks[sub], nn_t)
                S_all, V_all = S_all + S_t, V_all + V_t  # uncorrelated under independence
                test = PartCheck(int(kt.sum()), float(np.sqrt(np.mean(et**2))),
                                 float(np.sqrt(np.mean(sigt**2 * (1.0 + ht)))), float(zt.size), chit,
                                 chi2_sf(chit, float(zt.size)), rho_t, rho_tp)
        # three checks: χ² of the training fit, χ² of the held-out rows, structure (training and held-out pooled)
        ps = [p for p in (train.chi2_p, test.chi2_p if test is not None else float("nan"),
                          _normal_sf(S_all / math.sqrt(V_all)) if V_all > 0 else float("nan")) if p == p]
        p_block = min(1.0, len(ps) * min(ps)) if ps else float("nan")
        verdict = NOT_EXPLAINED if p_block < level else EXPLAINED
        ref = test if test is not None and test.rho == test.rho else train
        err = math.sqrt(max(ref.rho, 0.0)) * ref.rms_mm if ref.rho == ref.rho else 0.0
        deff = design_effect(zs, ks[sub], ranks[key]) if verdict == NOT_EXPLAINED else 1.0
        out.append(BlockCheck(block, label, train, test, p_block, verdict, float(err), deff))
    return tuple(out)


def adequacy_dict(checks: tuple[BlockCheck, ...], level: float = LEVEL) -> dict[str, Any]:
    """RESULT.json ``adequacy``: per block (``cable``, ``plane``, ``point``) the checks, p-value and verdict."""
    bad = [c.label for c in checks if not c.explained]
    return {
        "blocks": {c.block: c.to_dict() for c in checks},
        "level": level,
        "explained": not bad,
        "not_explained": bad,
        "meaning": "each residual block against its noise model, on the training fit and on the held-out rows: "
                   "RMS per reading (mm; the tracker per coordinate) vs the RMS the noise model expects, χ² with the "
                   "redundancy it rests on, and the correlation of a residual with those at the nearest poses (a "
                   "model error is smooth over the poses, noise is not); 'not explained' when the smallest "
                   f"p-value, Bonferroni-corrected over the checks, is below {level}; model_error_mm = the residual "
                   "part nearby poses share, √ρ·RMS",
    }


def widened_accuracy(accuracy: dict[str, Any], checks: tuple[BlockCheck, ...]) -> dict[str, Any]:
    """``accuracy`` widened where a block is not explained (the rule in the module docstring); unchanged otherwise.
    The covariance-only figures are kept under ``covariance_only``."""
    bad = [c for c in checks if not c.explained]
    if not bad or accuracy.get("tcp_rms_mm") is None:
        return accuracy
    worst = max(bad, key=lambda c: c.model_error_mm)
    e = worst.model_error_mm  # the largest model error; the largest design effect below
    t = worst.test
    chi_scale = max(1.0, t.chi2 / t.redundancy) if t is not None and t.redundancy > 0 else 1.0
    scale = math.sqrt(chi_scale * max(c.design_effect for c in bad))
    out = dict(accuracy)
    base = {k: accuracy[k] for k in ("tcp_rms_mm", "tcp_p95_mm", "tcp_max_mm") if k in accuracy}
    extra = 3.0 * e**2
    for k, v in base.items():
        if v is not None:
            out[k] = float(math.sqrt((scale * float(v)) ** 2 + extra))
    out["covariance_only"] = base
    out["widened"] = {
        "by_block": worst.label, "model_error_mm": e, "covariance_scale": scale,
        "rule": "a block is not explained by its noise model: predicted = √((s·covariance)² + 3·e²), e the residual "
                "part nearby poses share (mm per reading; a reading sees the TCP error along one of three "
                "directions), s² = the design effect (readings at nearby poses are not independent) × held-out χ²/n "
                "where above 1",
    }
    return out

