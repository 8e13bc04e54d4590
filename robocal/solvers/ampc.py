"""M8 AMPC: ADMM with multi-plane constraints (paper §III.B, eqs. (9)–(13)).

Variables: per plane j a point W_j (mm) on the plane and its unit normal γ_j, the kinematic and sensor block u
(the free DH, anchor, cable-offset and drift parameters, in the :class:`ScaledView`'s scaled units) and one
Lagrange multiplier Γ_j per plane. With φ_ij = γ_j·(P_ij − W_j)/σ_D (P_ij = TCP − D·z the contact point: the
problem's plane row) and ω_i the robust IRLS weight (1 for ``loss="linear"``), the augmented Lagrangian is, in
sum form,

    ℒ = ½ Σ_i r_cable,i² + ½ ‖r_prior‖² + Σ_j [ Γ_j Σ_{i∈j} ω_i φ_ij + ρ/2 Σ_{i∈j} φ_ij² ]           (9)

(each ½r² replaced by the robust loss for ``loss != "linear"``) plus the proximal terms
λ/2 (‖Δu‖² + ‖ΔW‖² + ‖Δγ‖²). Each iteration linearises the residuals at (u_t, W_t, γ_t), as (9) does, takes the
primal steps (10) W, (11) γ, (12) u, and then (13) Γ_j ← Γ_j + η ρ mean_ω φ_ij at the new point.

Primal steps (``sweep``):

- ``"joint"`` (default): the exact minimiser of the linearised (9) over (ΔW, Δγ, Δu) together, i.e. the
  stationarity equations (10)–(12) solved simultaneously (one small dense system; each plane adds three
  unknowns). (9) is one quadratic model in all three increments; (10)–(12) as printed are its block equations
  with the cross terms dropped.
- ``"gauss-seidel"``: the literal sequence (10) W with u and γ held, (11) γ with the new W, (12) one damped
  Gauss–Newton step in u on the new plane, each as printed (up to the choices below). Kept for comparison: the
  plane offsets/tilts are strongly correlated with the DH lengths/angles, so the alternation zig-zags and
  converges linearly and very slowly (six simulated rigs: after 200 sweeps the cost is still 1.1–18× the
  optimum, which "joint" reaches in 5 iterations and LM in 10).

Mapping onto the problem: γ_j is kept in the problem's chart n(t) = normalize(n0 + t1·e1 + t2·e2), so it is a
unit vector by construction (the normalisation after the update is implicit); W_j starts at the centroid of
plane j's contact points (projected onto the plane) and the problem's offset is c_j = γ_j·W_j. The returned
``x`` is the problem's full vector; ``problem.residual(result.x)`` is exactly the residual AMPC saw.

Documented choices where the paper is ambiguous or inconsistent:

- Multiplier: one scalar Γ_j per plane as in (13) (one per sample would ask N noisy dial readings to be met
  exactly by ~40 parameters: infeasible). It enforces mean_ω φ_ij = 0 per plane; the spread of φ is held by the
  ρ penalty. With the offset free the fixed point has Γ_j = 0, and ρ = 1 (default) makes it the problem's own
  weighted least-squares optimum (cable/σ_L, plane/σ_D, prior), the optimum LM (M3) seeks. ρ ≠ 1 re-weights the
  plane block (a stiffer or softer constraint), which changes the solution.
- 1/n vs 1/N: (9)–(12) mix 1/(nN), 1/N and, in (11), 1/n on the gradient against 1/N on the Hessian; 1/n there
  would scale the γ step by N/n (~50–160×) and is taken as a typo. Every data term here is a plain sum (the
  problem's cost), so N and n cancel between Hessian and gradient as they do in (10) and (12).
- Proximal term vs λI: the λ/2 (u_{t+1} − u_t)² term of (9) is what produces λI in the inverses of (10)–(12);
  they are one damping here, made unit-free: λ·I on the u block (whose scaled Hessian has a unit diagonal at the
  start) and λ·diag(H) on the W and γ blocks; one λ for all planes (λ_j = λ, likewise ρ_j = ρ, η_j = η). A
  proximal term vanishes at the fixed point, so λ does not regularise the solution (the paper's stated purpose);
  what keeps the DH parameters plausible is the problem's prior block, kept in (12). ``lam`` is the initial λ.
  With ``adapt=True`` (default) λ follows the gain ratio of each sweep (actual over predicted decrease of ℒ,
  Nielsen's rule with a 1/10 floor on the shrink factor); a sweep that would raise ℒ is redone with a larger λ
  (counted as a function evaluation, not an iteration). The paper's fixed λ is ``adapt=False``: measured, it
  converges from the set-up solution (fewer iterations on HSR-P: the first full step raises the cost 3× and
  then recovers) but from the nominal start it oscillated without converging (100 iterations, cost 8× the
  optimum) on an HSR-P split where the adaptive rule converged in 9: hence the default.
- Signs: (12) adds the constraint gradients with '+' while the cable term uses (L − L̂); read literally that
  ascends the constraint. All terms are taken as the descent direction of (9); Φ has the problem's sign
  (n·(P − D z) − c, n pointing to the tool side).
- W step (10): ∂φ/∂W = −γ/σ_D, so its Hessian ργγᵀ is rank one and the step is along γ_j only (only the offset
  changes). γ step (11): restricted to the tangent plane of the unit sphere (the free tilt coordinates of the
  chart): the radial component only rescales γ, which normalisation undoes, and the Hessian along γ is ~0. W_j is
  held while γ_j turns, so the plane pivots about its data centroid (decoupling tilt from offset).
- Multiplier update (13) uses Φ at t+1 (after the primal steps), the standard ADMM dual ascent, not Φ at t: it
  costs nothing extra (that residual is evaluated anyway) and makes Γ_j → 0 consistent at the fixed point.
- Box bounds: the u step (12) is the exact minimiser of the damped quadratic model inside the problem's
  plausibility box (bounded-variable least squares when the Newton step leaves the box), not a clipped Newton
  step: clipping made parameters at a bound cycle on and off it and stalled HSR-P fits for 100+ iterations.
- Robust losses (``loss``, ``f_scale`` as in LM): IRLS weights ω from :class:`ScaledView` on the cable and plane
  rows, refreshed every iteration, so the fixed point is LM's robust optimum; ``cost`` in the history is the
  problem's cost under that loss (LM's definition).
- Planes whose tilt/offset are not free keep γ_j/W_j (a fixed offset pivots the plane about the origin's foot
  point instead); without a plane block AMPC reduces to damped Gauss–Newton on the cable and prior rows.

Stopping: status 1 when the relative change of the cost is ≤ ``tol`` and the constraint residual
max_j |mean_ω φ_ij| (in units of σ_D) is ≤ √tol; status 2 when no damping makes ℒ decrease any more
(stationary); status 0 at ``max_iter``; -1 when the callback returns True; -2 on a non-finite residual (the last
finite iterate is returned). History: iteration 0 is the start, then one :class:`IterationRecord` per ADMM
iteration, ``extra``: ``constraint_rms`` (RMS of Φ, mm), ``constraint_mean`` (max_j |mean Φ_j|, mm),
``multiplier_norm`` (‖Γ‖ after (13)), ``lagrangian`` (ℒ at the new point with the new Γ, without the proximal
terms), ``at_bound`` (u parameters on a bound), ``lam`` (λ for the next sweep).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..kinematics import fk
from ..problem import CalibrationProblem
from . import register
from .base import (
    STATUS_CONVERGED_COST,
    STATUS_CONVERGED_STEP,
    STATUS_FAILED,
    STATUS_MAX_ITER,
    STATUS_STOPPED,
    Callback,
    IterationRecord,
    SolverResult,
    StopWatch,
)
from .common import ScaledView, box_qp

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = ["solve_ampc", "SWEEPS"]

SWEEPS = ("joint", "gauss-seidel")
LAM_MIN = 1e-12  # floor of the adapted damping
LAM_MAX = 1e12  # beyond this no step can lower the merit: stationary
LAM_SHRINK = 0.1  # strongest decrease of λ after a sweep that went as the model predicted


class _Point:
    """The problem's weighted residual, Jacobian and robust weights at one x."""

    def __init__(self, problem: CalibrationProblem, view: ScaledView, x: FloatArray) -> None:
        r, J = problem.residual_and_jacobian(x)
        cost_rows, w = view._robust(r)
        self.x = x
        self.r = r
        self.J = J
        self.w = w
        self.rows = cost_rows  # per-row cost under the loss (½r² for "linear")
        self.cost = float(np.sum(cost_rows))
        self.finite = bool(np.isfinite(self.cost) and np.all(np.isfinite(J)))


def solve_ampc(
    problem: CalibrationProblem,
    x0: FloatArray | None = None,
    *,
    callback: Callback | None = None,
    max_iter: int = 100,
    rho: float = 1.0,
    lam: float = 1e-9,
    eta: float = 1.0,
    tol: float = 1e-9,
    sweep: str = "joint",
    adapt: bool = True,
    max_retries: int = 30,
    loss: str = "linear",
    f_scale: float = 3.0,
    **ignored: object,
) -> SolverResult:
    """AMPC (M8) from ``x0`` (default ``problem.x0``; the pipeline passes the set-up-only LM solution).

    ``rho``: constraint coefficient ρ_j (1 = the problem's own plane weighting); ``lam``: initial relative damping
    λ_j of the primal steps; ``eta``: multiplier learning rate η_j in (0, 2); ``tol``: relative cost change (and
    √tol on the mean plane residual in σ_D units); ``sweep``: "joint" or "gauss-seidel"; ``adapt``: gain-ratio
    control of λ (False: the paper's fixed λ); ``max_retries``: redone primal steps per iteration before the
    point is declared stationary; ``loss``/``f_scale``: robust loss as in LM. All planes share ρ, λ, η;
    ``max_iter`` counts ADMM iterations (history records). Unknown options are ignored. Module docstring: the
    equations and every choice made where the paper is ambiguous.
    """
    if max_iter < 1:
        raise ValueError(f"max_iter must be at least 1, got {max_iter}")
    for name, v in (("rho", rho), ("lam", lam), ("eta", eta), ("tol", tol)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    if eta >= 2.0:
        raise ValueError(f"eta must be below 2 (the multiplier update diverges otherwise), got {eta!r}")
    if max_retries < 0:
        raise ValueError(f"max_retries must be at least 0, got {max_retries}")
    if sweep not in SWEEPS:
        raise ValueError(f"sweep must be one of {', '.join(SWEEPS)}, got {sweep!r}")
    watch = StopWatch()
    # the blocks are updated apart, so each row is weighted by its own σ (the L–D correlation is dropped)
    problem = problem.decorrelated()
    x_start = np.asarray(problem.x0 if x0 is None else x0, dtype=float).copy()
    if x_start.shape != (problem.n_params,):
        raise ValueError(f"x0 must have shape ({problem.n_params},), got {x_start.shape}")
    free_idx = np.flatnonzero(problem.free)
    x_start[free_idx] = np.clip(x_start[free_idx], problem.lower[free_idx], problem.upper[free_idx])
    view = ScaledView(problem, x_start, loss=loss, f_scale=f_scale)
    n = problem.n_samples
    npl = len(problem.plane_labels)
    plane_rows = problem.blocks.get("plane")
    cable_rows = slice(0, n)
    prior_rows = slice(problem.data_rows, problem.n_rows)
    pj = problem.plane_index  # (N,) plane of each sample
    # per-row weighting of the plane rows (noise model and robust row weight): φ_row = eff·Φ(mm)
    eff = (np.sqrt(problem.row_weight[plane_rows]) / problem.row_sigma[plane_rows] if plane_rows is not None
           else np.ones(n))
    # the multiplier of plane j acts on Σ ω κ φ, κ = eff / (its mean over the plane): at the least-squares optimum
    # (free offset) that sum is zero, so ADMM and LM share the optimum; κ = 1 with uniform weighting (the paper)
    ebar = np.bincount(pj, weights=eff, minlength=npl) / np.maximum(np.bincount(pj, minlength=npl), 1)
    kap = eff / np.maximum(ebar[pj], 1e-300)

    # u block: free parameters other than plane parameters, in the view's scaled units
    idx = view.idx
    kin = ~((idx >= problem.i_plane) & (idx < problem.i_drift))
    uidx = idx[kin]
    uscale = view.scale[kin]
    ulo, uhi = view.lower[kin], view.upper[kin]
    nu = uidx.size
    u = np.zeros(nu)
    width = uhi - ulo
    snap = 1e-10 * np.where(np.isfinite(width), width, 0.0)  # rounding of u + (bound − u)

    # plane blocks: tilt coordinates t (P, 2) in the problem's chart (deg) and a point W_j (P, 3) on each plane
    ip = problem.i_plane + 3 * np.arange(npl)
    on = plane_rows is not None
    tilt_free: BoolArray = np.stack([problem.free[ip], problem.free[ip + 1]], axis=1) & on
    off_free: BoolArray = problem.free[ip + 2] & on
    t = np.stack([x_start[ip], x_start[ip + 1]], axis=1)
    gamma, c_start, _, _ = problem._normals(x_start)
    tf = fk(problem.robot_of(x_start), problem.data.q_deg)
    contact = tf[:, :3, 3] - problem.data.D_mm[:, None] * tf[:, :3, 2]
    W = np.zeros((npl, 3))
    for j in range(npl):  # loop over planes (a handful), not samples
        m = contact[pj == j].mean(axis=0) if np.any(pj == j) else np.zeros(3)
        W[j] = m - (gamma[j] @ m - c_start[j]) * gamma[j]
    Gam = np.zeros(npl)
    # plane unknowns of the joint system: (plane, kind) with kind 0 = offset step s_j along γ_j, 1/2 = tilt t1/t2
    pvars = [(j, k) for j in range(npl) for k in range(3) if (off_free[j] if k == 0 else tilt_free[j, k - 1])]
    plane_active = bool(pvars)

    def compose(u_: FloatArray, t_: FloatArray, W_: FloatArray) -> FloatArray:
        x: FloatArray = x_start.copy()
        x[uidx] += uscale * u_
        x[uidx] = np.where(u_ <= ulo, problem.lower[uidx], np.where(u_ >= uhi, problem.upper[uidx], x[uidx]))
        if on:
            x[ip], x[ip + 1] = t_[:, 0], t_[:, 1]
            g, _, _, _ = problem._normals(x)
            x[ip + 2] = np.where(off_free, np.einsum("ij,ij->i", g, W_), x_start[ip + 2])
        return x

    nfev = 0

    def evaluate(x: FloatArray) -> _Point:
        nonlocal nfev
        nfev += 1
        return _Point(problem, view, x)

    def plane_terms(e: _Point) -> tuple[FloatArray, FloatArray, FloatArray]:
        """φ (N,) in σ_D units, ω (N,), and the per-plane weighted mean of φ (P,)."""
        if plane_rows is None:
            return np.zeros(n), np.zeros(n), np.zeros(npl)
        phi = e.r[plane_rows]
        om = e.w[plane_rows] ** 2
        sw = np.bincount(pj, weights=om * kap, minlength=npl)
        mean = np.bincount(pj, weights=om * kap * phi, minlength=npl) / np.maximum(sw, 1e-300)
        return phi, om, mean

    def tilt_jacobian(e: _Point) -> FloatArray:
        """∂φ/∂t (N, 2) per degree with the plane pivoting about W_j (about the origin where c is fixed)."""
        assert plane_rows is not None
        rows = np.arange(plane_rows.start, plane_rows.stop)
        Jt = np.stack([e.J[rows, ip[pj]], e.J[rows, ip[pj] + 1]], axis=1)  # c held fixed
        _, _, dn1, dn2 = problem._normals(e.x)
        piv = np.stack([np.einsum("ij,ij->i", dn1, W), np.einsum("ij,ij->i", dn2, W)], axis=1) * off_free[:, None]
        return np.asarray((Jt - piv[pj] * eff[:, None]) * tilt_free[pj], dtype=float)

    def lagrangian(e: _Point) -> float:
        """(9) at e without the proximal terms; for a robust loss ½ω r² is the loss itself (IRLS model of it)."""
        val = float(np.sum(e.rows[cable_rows]) + np.sum(e.rows[prior_rows]))
        if plane_rows is not None:
            phi, om, _ = plane_terms(e)
            val += float(np.sum(om * kap * Gam[pj] * phi) + rho * np.sum(e.rows[plane_rows]))
        return val

    def record(nit: int, e: _Point, step: float, held: int, lam_used: float) -> IterationRecord:
        phi, om, _ = plane_terms(e)
        phi_mm = np.where(eff > 0, phi / np.maximum(eff, 1e-300), 0.0)
        sw = np.bincount(pj, weights=om, minlength=npl)
        mean_mm = np.bincount(pj, weights=om * phi_mm, minlength=npl) / np.maximum(sw, 1e-300)
        return IterationRecord(
            nit=nit, cost=e.cost, block_rms=problem.block_rms(e.x), step=step, time_s=watch(),
            extra={
                "constraint_rms": float(np.sqrt(np.mean(phi_mm**2))),
                "constraint_mean": float(np.max(np.abs(mean_mm), initial=0.0)),
                "multiplier_norm": float(np.linalg.norm(Gam)),
                "lagrangian": lagrangian(e),
                "at_bound": float(held),
                "lam": float(lam_used),
            },
        )

    def finish(e: _Point, status: int, message: str, history: list[IterationRecord]) -> SolverResult:
        return SolverResult(x=e.x, status=status, message=message, nit=len(history) - 1, nfev=nfev, cost=e.cost,
                            history=tuple(history), time_s=watch(), method="ampc")

    def u_system(e: _Point) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Hessian (nu, nu) and gradient (nu,) of the linearised (9) in u, and the plane-row u Jacobian (N, nu)."""
        Jc = e.w[cable_rows, None] * e.J[cable_rows][:, uidx] * uscale
        Jr = e.J[prior_rows][:, uidx] * uscale
        H = Jc.T @ Jc + Jr.T @ Jr
        g = Jc.T @ (e.w[cable_rows] * e.r[cable_rows]) + Jr.T @ e.r[prior_rows]
        Jf = np.zeros((n, nu))
        if plane_rows is not None:
            phi, om, _ = plane_terms(e)
            Jf = e.J[plane_rows][:, uidx] * uscale
            H += rho * (Jf.T * om) @ Jf
            g += Jf.T @ (om * (rho * phi + kap * Gam[pj]))
        return H, g, Jf

    def joint_system(e: _Point) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Linearised (9) in (Δu, plane unknowns): Hessian, gradient and damping diagonal."""
        H_uu, g_u, Jf = u_system(e)
        if not plane_active:
            return H_uu, g_u, np.ones(nu)
        phi, om, _ = plane_terms(e)
        Gt = tilt_jacobian(e)
        A = np.zeros((n, len(pvars)))  # ∂φ/∂(plane unknowns)
        for col, (j, k) in enumerate(pvars):  # loop over plane unknowns (≤ 3 per plane), not samples
            sel = pj == j
            A[sel, col] = -eff[sel] if k == 0 else Gt[sel, k - 1]
        H_pp = rho * (A.T * om) @ A
        H_up = rho * (Jf.T * om) @ A
        H = np.block([[H_uu, H_up], [H_up.T, H_pp]])
        g = np.concatenate([g_u, A.T @ (om * (rho * phi + kap * Gam[pj]))])
        dpp = np.diag(H_pp)
        return H, g, np.concatenate([np.ones(nu), np.where(dpp > 0, dpp, 1.0)])

    def split(step: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        s, d = np.zeros(npl), np.zeros((npl, 2))
        for col, (j, k) in enumerate(pvars):
            if k == 0:
                s[j] = step[nu + col]
            else:
                d[j, k - 1] = step[nu + col]
        return step[:nu], s, d

    def plane_sweep(e: _Point, lam_: float) -> tuple[FloatArray, FloatArray]:
        """(10) then (11), each with the other blocks held: offset steps s (P,) mm and tilt steps δ (P, 2) deg."""
        phi, om, mean = plane_terms(e)
        # minimiser of the damped (10) along γ_j with per-row weights: Σω·eff·(ρφ + Γ) / (ρ(1 + λ)·Σω·eff²)
        num = np.bincount(pj, weights=om * eff * (rho * phi + kap * Gam[pj]), minlength=npl)
        den = rho * (1.0 + lam_) * np.bincount(pj, weights=om * eff**2, minlength=npl)
        s = np.where(off_free & (den > 0), num / np.maximum(den, 1e-300), 0.0)
        phi = phi - s[pj] * eff  # exact: φ is linear in W
        Gt = tilt_jacobian(e)
        a = om * (rho * phi + kap * Gam[pj])
        d = np.zeros((npl, 2))
        for j in np.flatnonzero(tilt_free.any(axis=1)):  # loop over planes, not samples
            sel = pj == j
            if not sel.any():
                continue
            mask = tilt_free[j]
            G = Gt[sel][:, mask]
            Hj = rho * (G.T * om[sel]) @ G
            Hj[np.diag_indices_from(Hj)] *= 1.0 + lam_
            d[j, mask] = -np.linalg.solve(Hj, G.T @ a[sel])
        return s, d

    cur = evaluate(x_start)  # compose(0, t0, W0) up to rounding: the start point itself
    history: list[IterationRecord] = [record(0, cur, 0.0, 0, lam)]
    if not cur.finite:
        return finish(cur, STATUS_FAILED, "non-finite residual at the start point", history)
    if callback is not None and callback(history[0]):
        return finish(cur, STATUS_STOPPED, "stopped by callback", history)

    status, message = STATUS_MAX_ITER, f"reached max_iter={max_iter}"
    ctol = float(np.sqrt(tol))
    lam_t, nu_t = lam, 2.0
    inf = np.full(len(pvars), np.inf)
    for nit in range(1, max_iter + 1):
        # primal model at the linearisation point; only its damping changes between retries
        if sweep == "joint":
            H, g, damp = joint_system(cur)
            lo, hi = np.concatenate([ulo - u, -inf]), np.concatenate([uhi - u, inf])
            base, W_mid, t_mid = cur, W, t
        else:
            if plane_active:
                s, d = plane_sweep(cur, lam_t)
                W_mid, t_mid = W + s[:, None] * gamma, t + d
                base = evaluate(compose(u, t_mid, W_mid))
            else:
                base, W_mid, t_mid = cur, W, t
            H, g, _ = u_system(base)
            damp, lo, hi = np.ones(nu), ulo - u, uhi - u
        merit = lagrangian(base)
        accepted: _Point | None = None
        for _ in range(max_retries + 1):
            step = box_qp(H + np.diag(lam_t * damp), g, lo, hi)
            du, s, d = split(step) if sweep == "joint" else (step, np.zeros(npl), np.zeros((npl, 2)))
            u_try = np.clip(u + du, ulo, uhi)
            u_try = np.where(u_try - ulo <= snap, ulo, np.where(uhi - u_try <= snap, uhi, u_try))  # exactly on a bound
            W_try, t_try = W_mid + s[:, None] * gamma, t_mid + d
            trial = evaluate(compose(u_try, t_try, W_try))
            if not adapt:  # the paper's fixed λ: every finite sweep is taken
                accepted = trial if trial.finite else None
                break
            predicted = -float(g @ step + 0.5 * step @ (H @ step))
            gain = (merit - lagrangian(trial)) / predicted if trial.finite and predicted > 0 else -1.0
            if gain > 0:
                accepted = trial
                lam_t = max(lam_t * max(LAM_SHRINK, 1.0 - (2.0 * gain - 1.0) ** 3), LAM_MIN)
                nu_t = 2.0
                break
            lam_t *= nu_t
            nu_t *= 2.0
            if lam_t > LAM_MAX:
                break
        if accepted is None:
            if adapt:
                status, message = STATUS_CONVERGED_STEP, "no step lowers the augmented Lagrangian any more"
            else:
                status, message = STATUS_FAILED, "non-finite residual; returning the last finite iterate"
            break
        snorm = float(np.linalg.norm(u_try - u))
        nheld = int(np.sum((u_try <= ulo) | (u_try >= uhi)))
        u, t, W = u_try, t_try, W_try
        gamma, _, _, _ = problem._normals(accepted.x)
        _, _, mean_new = plane_terms(accepted)
        if plane_rows is not None:
            Gam = Gam + eta * rho * mean_new  # (13), Φ at t+1
        cost_old = cur.cost
        cur = accepted
        rec = record(nit, cur, snorm, nheld, lam_t)
        history.append(rec)
        if callback is not None and callback(rec):
            status, message = STATUS_STOPPED, "stopped by callback"
            break
        cmax = float(np.max(np.abs(mean_new), initial=0.0))
        if abs(cost_old - cur.cost) <= tol * max(cost_old, 1e-300) and cmax <= ctol:
            status, message = STATUS_CONVERGED_COST, "relative cost change and mean constraint residual below tol"
            break
    return finish(cur, status, message, history)


register("ampc", solve_ampc)
