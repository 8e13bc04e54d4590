"""Variance components: how noisy the cable, the dial and the joint readings really are, from the fit itself.

The data rows of a :class:`~robocal.problem.CalibrationProblem` have variances
σ²_row = σ_L²·[cable row] + σ_D²·[plane row] + κ·v_q,row, where v_q is what the stated repeatability σ_q adds to
that row (problem docstring) and κ scales it. Given a solution x, one update of the components θ = (σ_L², σ_D², κ)
is, for each component k with design V_k (diagonal),

- Förstner / Helmert (REML-like): θ_k ← θ_k · Σ wᵢ vᵢ² V_k,i / σᵢ⁴  ÷  Σ wᵢ V_k,i (1 − hᵢ) / σᵢ²
- maximum likelihood:             θ_k ← θ_k · Σ wᵢ vᵢ² V_k,i / σᵢ⁴  ÷  Σ wᵢ V_k,i / σᵢ²

with vᵢ the residual (mm), hᵢ the diagonal of the whitened hat matrix J (JᵀJ)⁻¹ Jᵀ (priors included in JᵀJ, so a
parameter held by its prior takes no redundancy) and wᵢ ∈ {0, 1} a robust mask that leaves out rows beyond
``clip`` robust σ of their block (gross glitches must not inflate the noise). The redundancy of component k is
r_k = Σ θ_k V_k,i (1 − hᵢ)/σᵢ²: how many of the rows' degrees of freedom are left to estimate it. Re-solving with
the new weights and updating again is the fixed point the pipeline iterates; the stated sensor noise is a floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .kinematics import N_DH, N_KIN
from .metrics import within_robust
from .problem import CalibrationProblem

FloatArray = NDArray[np.float64]

VCE_METHODS = ("forstner", "ml")


@dataclass(frozen=True)
class NoiseLevels:
    """σ_L (mm), σ_D (mm) and the repeatability σ_q (deg, per joint)."""

    sigma_L_mm: float
    sigma_D_mm: float
    sigma_q_deg: tuple[float, ...]

    def astuple(self) -> tuple[float, float, FloatArray]:
        return self.sigma_L_mm, self.sigma_D_mm, np.asarray(self.sigma_q_deg, dtype=float)

    def change(self, other: NoiseLevels) -> float:
        """Largest relative change of a σ against ``other``."""
        a = np.array([self.sigma_L_mm, self.sigma_D_mm, *self.sigma_q_deg])
        b = np.array([other.sigma_L_mm, other.sigma_D_mm, *other.sigma_q_deg])
        ok = b > 0
        return float(np.max(np.abs(a[ok] / b[ok] - 1.0), initial=0.0))


@dataclass(frozen=True)
class NoiseEstimate:
    """The estimated levels, the stated floors, and per-block redundancy (what the estimate rests on)."""

    levels: NoiseLevels
    stated: NoiseLevels
    method: str
    redundancy: dict[str, float]
    rows: dict[str, int]
    iterations: int = 0
    converged: bool = False
    at_floor: tuple[str, ...] = ()
    masked_rows: int = 0
    history: tuple[NoiseLevels, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        lv, st = self.levels, self.stated
        return {
            "sigma_L_mm": lv.sigma_L_mm,
            "sigma_D_mm": lv.sigma_D_mm,
            "sigma_q_deg": list(lv.sigma_q_deg),
            "stated": {"sigma_L_mm": st.sigma_L_mm, "sigma_D_mm": st.sigma_D_mm, "sigma_q_deg": list(st.sigma_q_deg)},
            "method": self.method,
            "redundancy": dict(self.redundancy),
            "rows": dict(self.rows),
            "iterations": self.iterations,
            "converged": self.converged,
            "at_floor": list(self.at_floor),
            "masked_rows": self.masked_rows,
            "meaning": "variance components estimated on the final fit (floors: the stated sensor noise); "
                       "redundancy = the residual degrees of freedom each estimate rests on",
        }


def levels_of(problem: CalibrationProblem) -> NoiseLevels:
    sl, sd, sq = problem.noise
    return NoiseLevels(float(sl), float(sd), tuple(float(v) for v in sq))


def robust_mask(problem: CalibrationProblem, r_white: FloatArray, clip: float) -> NDArray[np.bool_]:
    """Data rows within ``clip`` robust σ (1.4826·MAD) of their block's median (whitened residuals)."""
    keep = ~problem.row_out  # a reading left out is no row of any component
    for name in ("cable", "plane", "point"):
        sl = problem.blocks.get(name)
        if sl is None:
            continue
        z, inside = r_white[sl], keep[sl]
        keep[sl] &= within_robust(z, clip, z[inside] if inside.any() else z)
    return keep


def _hat(Jw: FloatArray, free: NDArray[np.bool_], n: int, paired: bool) -> tuple[FloatArray, FloatArray]:
    """Whitened hat matrix pieces: per-sample (r × r) blocks of the data rows (N, r, r) and the diagonal of all rows
    (n_rows,), with JᵀJ over the free columns and all rows (priors included)."""
    Jf = Jw[:, free]
    N = Jf.T @ Jf
    try:  # H = J N⁻¹ Jᵀ = AᵀA with A = L⁻¹Jᵀ (N = LLᵀ); the pseudo-inverse only for a singular N
        L = np.linalg.cholesky(N)
        A = np.linalg.inv(L) @ Jf.T  # p × p inverse, not a triangular solve: scipy.linalg costs 0.13 s to import
        M, Jr = A.T, A.T  # row i of the hat matrix pieces: M[i]·Jr[j]
    except np.linalg.LinAlgError:
        M, Jr = Jf @ np.linalg.pinv(N, hermitian=True), Jf
    diag = np.einsum("ij,ij->i", M, Jr)
    H = np.empty((n, 2, 2) if paired else (n, 1, 1))
    H[:, 0, 0] = diag[:n]
    if paired:
        H[:, 1, 1] = diag[n:2 * n]
        H[:, 0, 1] = np.einsum("ij,ij->i", M[:n], Jr[n:2 * n])
        H[:, 1, 0] = np.einsum("ij,ij->i", M[n:2 * n], Jr[:n])
    return H, np.asarray(diag, dtype=float)


@dataclass(frozen=True)
class ComponentStep:
    """One update of the components at a fixed solution."""

    levels: NoiseLevels
    prior: tuple[float, float] | None  # (length mm, angle deg) spread, when estimated
    redundancy: dict[str, float]
    masked: int


def component_step(problem: CalibrationProblem, raw_r: FloatArray, raw_J: FloatArray, stated: NoiseLevels,
                   method: str = "forstner", clip: float = 5.0, prior: bool = False) -> ComponentStep:
    """Variance components (and optionally the DH prior spread) from the raw rows at a solution, weighted by the
    problem's current levels; floored at ``stated``."""
    if method not in VCE_METHODS:
        raise ValueError(f"variance component method must be one of {', '.join(VCE_METHODS)}, got {method!r}")
    if np.any(problem.row_weight != 1.0):  # the components describe the rows as measured; the mask is robust
        problem = problem.with_row_weights(np.ones(problem.data_rows))
    r, Jw = problem.whiten(raw_r, raw_J)
    assert Jw is not None
    n = problem.n_samples
    paired = problem.config.use_plane
    nr = 2 if paired else 1
    H, hdiag = _hat(Jw, problem.free, n, paired)
    rw = np.stack([r[:n], r[n:2 * n]], axis=1) if paired else r[:n, None]  # whitened pairs (N, r)
    mask = robust_mask(problem, r[: problem.data_rows], clip) & ~problem.row_out
    keep = mask[:n] & (mask[n:2 * n] if paired else True)
    w = keep.astype(float)
    W = problem.whitening()[:, :nr, :nr]
    sl, sd, sq = problem.noise
    vc, vp, cp = problem.joint_variance(sq)
    V: dict[str, FloatArray] = {}
    E = np.zeros((n, nr, nr))
    E[:, 0, 0] = 1.0
    V["cable"] = E
    if paired:
        E = np.zeros((n, 2, 2))
        E[:, 1, 1] = 1.0
        V["plane"] = E
    if np.any(vc + vp > 0):
        E = np.zeros((n, nr, nr))
        E[:, 0, 0] = vc
        if paired:
            E[:, 1, 1] = vp
            E[:, 0, 1] = E[:, 1, 0] = cp
        V["joint"] = E
    theta = {"cable": sl**2, "plane": sd**2, "joint": 1.0}
    I_H = np.eye(nr)[None] - H
    new: dict[str, float] = {}
    redundancy: dict[str, float] = {}
    for k, Vk in V.items():
        Vt = W @ Vk @ W.transpose(0, 2, 1)  # the component in whitened coordinates
        num = float(np.sum(w * np.einsum("ni,nij,nj->n", rw, Vt, rw)))
        tr_red = np.einsum("nij,nji->n", Vt, I_H)
        den = float(np.sum(w * (tr_red if method == "forstner" else np.einsum("nii->n", Vt))))
        redundancy[k] = float(theta[k] * np.sum(w * tr_red))
        if den > 0 and num > 0:
            new[k] = theta[k] * num / den
    levels = NoiseLevels(
        max(stated.sigma_L_mm, float(np.sqrt(new.get("cable", sl**2)))),
        max(stated.sigma_D_mm, float(np.sqrt(new.get("plane", sd**2)))),
        tuple(float(v) for v in np.maximum(np.asarray(stated.sigma_q_deg), np.sqrt(new.get("joint", 1.0)) * sq)),
    )
    spread: tuple[float, float] | None = None
    dh = np.flatnonzero(problem.free[:N_KIN])
    if prior and dh.size:
        sl_p = problem.blocks["prior"]
        rp, hp = r[sl_p], hdiag[sl_p]
        is_len = np.array([problem.units[i] == "mm" for i in dh], dtype=bool)
        is_ang = ~is_len & (dh < N_DH)  # the tilts keep their own prior (ProblemConfig.prior_tilt_deg)
        cur = [float(problem.config.prior_len_mm), float(problem.config.prior_ang_deg)]  # the base spreads
        for g, (name, sel) in enumerate((("prior_length", is_len), ("prior_angle", is_ang))):
            if not sel.any():
                continue
            red = float(np.sum(1.0 - hp[sel]))
            redundancy[name] = red
            den_p = red if method == "forstner" else float(sel.sum())
            cur[g] *= float(np.sqrt(np.sum(rp[sel] ** 2) / max(den_p, 1e-9)))
        spread = (cur[0], cur[1])
    return ComponentStep(levels, spread, redundancy, int(n - keep.sum()))


# the fixed-point iteration of the components at one solution converges slowly where a component heads for its floor
# (the dial's σ shrank 1.5 % per step for 45 steps on the accuracy benchmark's rig): squared extrapolation
# (SQUAREM, Varadhan & Roland 2008) in log σ, at most this far along the last two steps' direction
SQUAREM_MAX_STEP = 8.0


def settle_at(problem: CalibrationProblem, x: FloatArray, stated: NoiseLevels, method: str = "forstner",
              clip: float = 5.0, prior_bounds: tuple[tuple[float, float], tuple[float, float]] | None = None,
              tol: float = 0.005, max_iter: int = 50) -> tuple[CalibrationProblem, ComponentStep, int]:
    """Iterate :func:`component_step` at the fixed solution ``x`` to its fixed point (rows and joint gains are
    computed once, at ``x``), accelerated: after every two steps the levels are extrapolated (SQUAREM in log σ,
    floored at ``stated`` and within the prior bounds) and the iteration goes on from there; it stops at the first
    step that changes no σ by ``tol`` or more (relative). With ``prior_bounds`` = ((len_lo, len_hi) mm, (ang_lo,
    ang_hi) deg) the DH prior spread is estimated too, within those bounds. Returns the re-weighted problem, the
    last step and the steps taken."""
    raw_r, raw_J = problem.raw_residual_and_jacobian(x)
    prob = problem.with_noise(*levels_of(problem).astuple(), x=x)
    with_prior = prior_bounds is not None
    with np.errstate(divide="ignore"):  # a component stated as 0 (e.g. no repeatability) has log -inf
        floor = np.log(np.array([stated.sigma_L_mm, stated.sigma_D_mm, *stated.sigma_q_deg]))

    def vec(p: CalibrationProblem) -> FloatArray:
        lv = levels_of(p)
        v = [lv.sigma_L_mm, lv.sigma_D_mm, *lv.sigma_q_deg]
        if with_prior:
            v += [p.config.prior_len_mm, p.config.prior_ang_deg]
        with np.errstate(divide="ignore"):
            return np.asarray(np.log(np.asarray(v, dtype=float)), dtype=float)

    def at(p: CalibrationProblem, v: FloatArray) -> CalibrationProblem:
        sig = np.exp(np.maximum(v[:8], floor))
        p = p.with_noise(float(sig[0]), float(sig[1]), sig[2:8])
        if with_prior and prior_bounds is not None:
            p = p.with_prior(float(np.clip(np.exp(v[8]), *prior_bounds[0])),
                             float(np.clip(np.exp(v[9]), *prior_bounds[1])))
        return p

    def update(p: CalibrationProblem) -> tuple[CalibrationProblem, ComponentStep, float]:
        step = component_step(p, raw_r, raw_J, stated, method, clip, prior=with_prior)
        change = step.levels.change(levels_of(p))
        q = p.with_noise(*step.levels.astuple())
        if step.prior is not None and prior_bounds is not None:
            pl = float(np.clip(step.prior[0], *prior_bounds[0]))
            pa = float(np.clip(step.prior[1], *prior_bounds[1]))
            change = max(change, abs(pl / p.config.prior_len_mm - 1), abs(pa / p.config.prior_ang_deg - 1))
            q = q.with_prior(pl, pa)
        return q, step, change

    step = ComponentStep(levels_of(prob), None, {}, 0)
    it = 0
    trail: list[CalibrationProblem] = [prob]  # the points since the last extrapolation
    while it < max_iter:
        prob, step, change = update(prob)
        it += 1
        if change < tol:
            break
        trail.append(prob)
        if len(trail) == 3:
            v0, v1, v2 = (vec(p) for p in trail)
            live = np.isfinite(v0) & np.isfinite(v1) & np.isfinite(v2)  # a component at 0 stays there
            r, w = np.where(live, v1 - v0, 0.0), np.where(live, v2 - 2 * v1 + v0, 0.0)
            nw = float(np.linalg.norm(w))
            alpha = -min(float(np.linalg.norm(r)) / nw, SQUAREM_MAX_STEP) if nw > 0 else -1.0
            if alpha < -1.0:  # -1 is the plain two steps (v2)
                prob = at(prob, np.where(live, v0 - 2 * alpha * r + alpha**2 * w, v2))
            trail = [prob]
    return prob, step, it


def vce_step(problem: CalibrationProblem, x: FloatArray, stated: NoiseLevels, method: str = "forstner",
             clip: float = 5.0) -> tuple[NoiseLevels, dict[str, float], int]:
    """One variance-component update at the solution ``x``: new levels, redundancy per component, masked samples."""
    raw_r, raw_J = problem.raw_residual_and_jacobian(x)
    st = component_step(problem, raw_r, raw_J, stated, method, clip)
    return st.levels, st.redundancy, st.masked
