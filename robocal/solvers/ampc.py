"""M8 AMPC: ADMM with multi-plane constraints (paper §III.B, eqs. (9)–(13)).

Per plane j a point W_j (mm) and unit normal γ_j, the kinematic and sensor block u (free parameters other than
the plane ones, in the :class:`ScaledView`'s scaled units) and one Lagrange multiplier Γ_j. Each iteration
linearises the residuals at the current point, takes the primal steps (10) W, (11) γ, (12) u — jointly
(``sweep="joint"``, default: the exact minimiser of the linearised (9)) or one after the other as printed
(``"gauss-seidel"``) — and then the multiplier step (13). :class:`AMPCState` holds the iterate and has one method
per equation. docs/ampc.md explains the mapping onto the problem and every choice made where the paper is
ambiguous.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..kinematics import fk
from .base import STATUS_CONVERGED_COST, STATUS_CONVERGED_STEP, STATUS_FAILED
from .common import ScaledView, box_qp
from .loop import IterationLoop, Solver
from .options import SolverOptions, check_int, check_one_of, check_positive

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

__all__ = ["AMPCOptions", "AMPCState", "SWEEPS", "solve_ampc"]

SWEEPS = ("joint", "gauss-seidel")
LAM_MIN = 1e-12  # floor of the adapted damping
LAM_MAX = 1e12  # beyond this no step can lower the merit: stationary
LAM_SHRINK = 0.1  # strongest decrease of λ after a sweep that went as the model predicted


@dataclass(frozen=True)
class AMPCOptions(SolverOptions):
    """AMPC (M8). ``rho``: constraint coefficient ρ_j (1 = the problem's own plane weighting); ``lam``: initial
    relative damping λ_j of the primal steps; ``eta``: multiplier learning rate η_j in (0, 2); ``tol``: relative
    cost change (and √tol on the mean plane residual in σ_D units); ``sweep``: "joint" or "gauss-seidel";
    ``adapt``: gain-ratio control of λ (False: the paper's fixed λ); ``max_retries``: redone primal steps per
    iteration before the point is declared stationary; ``loss``/``f_scale``: robust loss as in LM (IRLS weights).
    All planes share ρ, λ, η; ``max_iter`` (100) counts ADMM iterations. Deterministic (``seed`` unused)."""

    rho: float = 1.0
    lam: float = 1e-9
    eta: float = 1.0
    tol: float = 1e-9
    sweep: str = "joint"
    adapt: bool = True
    max_retries: int = 30

    def validate(self) -> None:
        super().validate()
        for name in ("rho", "lam", "eta", "tol"):
            check_positive(name, getattr(self, name))
        if self.eta >= 2.0:
            raise ValueError(f"eta must be below 2 (the multiplier update diverges otherwise), got {self.eta!r}")
        check_one_of("sweep", self.sweep, SWEEPS)
        if not isinstance(self.adapt, bool | np.bool_):
            raise ValueError(f"adapt must be True or False, got {self.adapt!r}")
        check_int("max_retries", self.max_retries, 0)


class _Point:
    """The problem's weighted residual, Jacobian and robust weights at one x."""

    def __init__(self, view: ScaledView, x: FloatArray) -> None:
        r, J = view.problem.residual_and_jacobian(x)
        cost_rows, w = view.robust(r)
        self.x = x
        self.r = r
        self.J = J
        self.w = w
        self.rows = cost_rows  # per-row cost under the loss (½r² for "linear")
        self.cost = float(np.sum(cost_rows))
        self.finite = bool(np.isfinite(self.cost) and np.all(np.isfinite(J)))


@dataclass(frozen=True)
class _Layout:
    """Which rows and parameters are which; fixed for a run."""

    view: ScaledView
    plane_rows: slice | None  # the plane block Φ (N rows), None without plane constraints
    fit_rows: slice | IntArray  # the other data rows: cable (and 3D point) rows
    prior_rows: slice
    pj: IntArray  # (N,) plane of each sample
    uidx: IntArray  # parameters of the u block
    uscale: FloatArray
    ulo: FloatArray
    uhi: FloatArray
    snap: FloatArray  # rounding of u + (bound − u): closer than this is on the bound
    ip: IntArray  # (P,) index of plane j's first parameter (t1; t2, offset follow)
    tilt_free: BoolArray  # (P, 2)
    off_free: BoolArray  # (P,)
    pvars: tuple[tuple[int, int], ...]  # plane unknowns (j, kind): kind 0 offset step along γ_j, 1/2 tilt t1/t2
    # per-row weighting of the plane rows (noise model × robust row weight): φ = eff·Φ(mm); the multiplier of plane
    # j acts on Σ ω κ φ with κ = eff / (its plane mean), which is zero at the least-squares optimum (free offset),
    # so ADMM and LM share the optimum; with uniform weighting eff is 1/σ_D and κ = 1 (the paper)
    eff: FloatArray
    kap: FloatArray

    @classmethod
    def of(cls, view: ScaledView) -> _Layout:
        problem = view.problem
        plane_rows = problem.blocks.get("plane")
        if plane_rows is None:
            fit_rows: slice | IntArray = slice(0, problem.data_rows)
        elif "point" not in problem.blocks:
            fit_rows = problem.blocks["cable"]
        else:
            c, p = problem.blocks["cable"], problem.blocks["point"]
            fit_rows = np.r_[c.start:c.stop, p.start:p.stop].astype(np.int64)
        kin = ~((view.idx >= problem.i_plane) & (view.idx < problem.i_drift))
        ulo, uhi = view.lower[kin], view.upper[kin]
        width = uhi - ulo
        npl = len(problem.plane_labels)
        ip = problem.i_plane + 3 * np.arange(npl)
        on = plane_rows is not None
        tilt_free = np.stack([problem.free[ip], problem.free[ip + 1]], axis=1) & on
        off_free = problem.free[ip + 2] & on
        pvars = tuple((j, k) for j in range(npl) for k in range(3)
                      if (off_free[j] if k == 0 else tilt_free[j, k - 1]))
        pj = problem.plane_index
        eff = (np.sqrt(problem.row_weight[plane_rows]) / problem.row_sigma[plane_rows] if plane_rows is not None
               else np.ones(pj.size))
        ebar = np.bincount(pj, weights=eff, minlength=npl) / np.maximum(np.bincount(pj, minlength=npl), 1)
        kap = eff / np.maximum(ebar[pj], 1e-300)
        return cls(view, plane_rows, fit_rows, slice(problem.data_rows, problem.n_rows), pj,
                   view.idx[kin], view.scale[kin], ulo, uhi, 1e-10 * np.where(np.isfinite(width), width, 0.0),
                   ip, tilt_free, off_free, pvars, eff, kap)

    def compose(self, u: FloatArray, t: FloatArray, W: FloatArray) -> FloatArray:
        """The problem's full x (n_params,) of (u, t, W): offsets c_j = γ_j·W_j where free."""
        problem = self.view.problem
        x: FloatArray = self.view.x_ref.copy()
        x[self.uidx] += self.uscale * u
        x[self.uidx] = np.where(u <= self.ulo, problem.lower[self.uidx],
                                np.where(u >= self.uhi, problem.upper[self.uidx], x[self.uidx]))
        if self.plane_rows is not None:
            x[self.ip], x[self.ip + 1] = t[:, 0], t[:, 1]
            g, _, _, _ = problem.plane_normals(x)
            x[self.ip + 2] = np.where(self.off_free, np.einsum("ij,ij->i", g, W), self.view.x_ref[self.ip + 2])
        return x

    def evaluate(self, x: FloatArray) -> _Point:
        """The problem at x, counted as one function evaluation."""
        self.view.nfev += 1
        return _Point(self.view, x)


@dataclass
class AMPCState:
    """One ADMM iterate: u (scaled kinematic block), tilt chart coordinates t (P, 2) deg, plane points W (P, 3)
    mm, normals γ (P, 3), multipliers Γ (P,), damping λ and its growth factor; ``point`` is the problem evaluated
    at the iterate. One method per equation of the paper: :meth:`lagrangian` (9), :meth:`w_update` (10),
    :meth:`gamma_update` (11), :meth:`u_system` (12), :meth:`multiplier_update` (13); :meth:`joint_system` is
    (10)–(12) solved together and :meth:`iterate` one whole ADMM iteration."""

    lay: _Layout
    opts: AMPCOptions
    u: FloatArray
    t: FloatArray
    W: FloatArray
    gamma: FloatArray
    Gam: FloatArray
    lam: float
    grow: float
    point: _Point

    @classmethod
    def start(cls, view: ScaledView, opts: AMPCOptions) -> AMPCState:
        """u = 0 at the view's start, γ_j and t_j from it, W_j the centroid of plane j's contact points projected
        onto the plane, Γ = 0."""
        lay = _Layout.of(view)
        problem, x0 = view.problem, view.x_ref
        npl = len(problem.plane_labels)
        t = np.stack([x0[lay.ip], x0[lay.ip + 1]], axis=1)
        gamma, c0, _, _ = problem.plane_normals(x0)
        tf = fk(problem.robot_of(x0), problem.data.q_deg)
        contact = tf[:, :3, 3] - problem.data.D_mm[:, None] * tf[:, :3, 2]
        W = np.zeros((npl, 3))
        for j in range(npl):  # loop over planes (a handful), not samples
            m = contact[lay.pj == j].mean(axis=0) if np.any(lay.pj == j) else np.zeros(3)
            W[j] = m - (gamma[j] @ m - c0[j]) * gamma[j]
        u = np.zeros(lay.uidx.size)
        # the start point itself (compose(0, t0, W0) reproduces it only up to rounding)
        return cls(lay, opts, u, t, W, gamma, np.zeros(npl), opts.lam, 2.0, lay.evaluate(x0.copy()))

    def plane_terms(self, e: _Point) -> tuple[FloatArray, FloatArray, FloatArray]:
        """φ (N,) in σ_D units, IRLS weights ω (N,), and the per-plane weighted mean of φ (P,)."""
        lay = self.lay
        npl = self.Gam.size
        if lay.plane_rows is None:
            n = lay.pj.size
            return np.zeros(n), np.zeros(n), np.zeros(npl)
        phi = e.r[lay.plane_rows]
        om = e.w[lay.plane_rows] ** 2
        sw = np.bincount(lay.pj, weights=om * lay.kap, minlength=npl)
        mean = np.bincount(lay.pj, weights=om * lay.kap * phi, minlength=npl) / np.maximum(sw, 1e-300)
        return phi, om, mean

    def tilt_jacobian(self, e: _Point) -> FloatArray:
        """∂φ/∂t (N, 2) per degree with the plane pivoting about W_j (about the origin where c is fixed)."""
        lay = self.lay
        assert lay.plane_rows is not None
        rows = np.arange(lay.plane_rows.start, lay.plane_rows.stop)
        Jt = np.stack([e.J[rows, lay.ip[lay.pj]], e.J[rows, lay.ip[lay.pj] + 1]], axis=1)  # c held fixed
        _, _, dn1, dn2 = lay.view.problem.plane_normals(e.x)
        piv = np.stack([np.einsum("ij,ij->i", dn1, self.W), np.einsum("ij,ij->i", dn2, self.W)], axis=1)
        piv *= lay.off_free[:, None]
        return np.asarray((Jt - piv[lay.pj] * lay.eff[:, None]) * lay.tilt_free[lay.pj], dtype=float)

    # ----------------------------------------------------------------- the paper's equations
    def lagrangian(self, e: _Point) -> float:
        """Eq. (9) at ``e`` without the proximal terms; for a robust loss ½ω r² is the loss itself (its IRLS
        model)."""
        lay = self.lay
        val = float(np.sum(e.rows[lay.fit_rows]) + np.sum(e.rows[lay.prior_rows]))
        if lay.plane_rows is not None:
            phi, om, _ = self.plane_terms(e)
            val += float(np.sum(om * lay.kap * self.Gam[lay.pj] * phi) + self.opts.rho * np.sum(e.rows[lay.plane_rows]))
        return val

    def w_update(self, e: _Point, lam: float) -> FloatArray:
        """Eq. (10), u and γ held: the step s_j (P,) mm of W_j along γ_j (∂φ_i/∂W = −eff_i·γ, so the Hessian is
        rank one and only the offset moves): Σω·eff·(ρφ + κΓ) / (ρ(1 + λ)·Σω·eff²) per plane."""
        lay, rho = self.lay, self.opts.rho
        phi, om, _ = self.plane_terms(e)
        npl = self.Gam.size
        num = np.bincount(lay.pj, weights=om * lay.eff * (rho * phi + lay.kap * self.Gam[lay.pj]), minlength=npl)
        den = rho * (1.0 + lam) * np.bincount(lay.pj, weights=om * lay.eff**2, minlength=npl)
        return np.where(lay.off_free & (den > 0), num / np.maximum(den, 1e-300), 0.0)

    def gamma_update(self, e: _Point, s: FloatArray, lam: float) -> FloatArray:
        """Eq. (11) with the W step ``s`` of (10) applied and u held: the tilt steps δ (P, 2) deg of γ_j in the
        tangent plane of the unit sphere (the chart's free tilt coordinates), the plane pivoting about W_j."""
        lay, rho = self.lay, self.opts.rho
        phi, om, _ = self.plane_terms(e)
        phi = phi - s[lay.pj] * lay.eff  # exact: φ is linear in W
        Gt = self.tilt_jacobian(e)
        a = om * (rho * phi + lay.kap * self.Gam[lay.pj])
        d = np.zeros((self.Gam.size, 2))
        for j in np.flatnonzero(lay.tilt_free.any(axis=1)):  # loop over planes, not samples
            sel = lay.pj == j
            if not sel.any():
                continue
            mask = lay.tilt_free[j]
            G = Gt[sel][:, mask]
            Hj = rho * (G.T * om[sel]) @ G
            Hj[np.diag_indices_from(Hj)] *= 1.0 + lam
            d[j, mask] = -np.linalg.solve(Hj, G.T @ a[sel])
        return d

    def u_system(self, e: _Point) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Eq. (12): Hessian (nu, nu) and gradient (nu,) of the linearised (9) in u — cable (and point) rows,
        prior rows, and the plane rows with ρ and Γ — and the plane rows' u Jacobian (N, nu). The u step is their
        damped minimiser inside the plausibility box."""
        lay, rho = self.lay, self.opts.rho
        Jc = e.w[lay.fit_rows, None] * e.J[lay.fit_rows][:, lay.uidx] * lay.uscale
        Jr = e.J[lay.prior_rows][:, lay.uidx] * lay.uscale
        H = Jc.T @ Jc + Jr.T @ Jr
        g = Jc.T @ (e.w[lay.fit_rows] * e.r[lay.fit_rows]) + Jr.T @ e.r[lay.prior_rows]
        Jf = np.zeros((lay.pj.size, lay.uidx.size))
        if lay.plane_rows is not None:
            phi, om, _ = self.plane_terms(e)
            Jf = e.J[lay.plane_rows][:, lay.uidx] * lay.uscale
            H += rho * (Jf.T * om) @ Jf
            g += Jf.T @ (om * (rho * phi + lay.kap * self.Gam[lay.pj]))
        return H, g, Jf

    def multiplier_update(self, e: _Point) -> FloatArray:
        """Eq. (13) with Φ at t+1 (``e``, after the primal steps): Γ_j ← Γ_j + η ρ mean_ω φ_ij. Returns the
        per-plane mean of φ it used (P,)."""
        _, _, mean = self.plane_terms(e)
        if self.lay.plane_rows is not None:
            self.Gam = self.Gam + self.opts.eta * self.opts.rho * mean
        return mean

    def joint_system(self, e: _Point) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(10)–(12) solved together: Hessian, gradient and damping diagonal of the linearised (9) in (Δu, plane
        unknowns ``pvars``) — the block equations with their cross terms."""
        lay, rho = self.lay, self.opts.rho
        H_uu, g_u, Jf = self.u_system(e)
        nu = lay.uidx.size
        if not lay.pvars:
            return H_uu, g_u, np.ones(nu)
        phi, om, _ = self.plane_terms(e)
        Gt = self.tilt_jacobian(e)
        A = np.zeros((lay.pj.size, len(lay.pvars)))  # ∂φ/∂(plane unknowns)
        for col, (j, k) in enumerate(lay.pvars):  # loop over plane unknowns (≤ 3 per plane), not samples
            sel = lay.pj == j
            A[sel, col] = -lay.eff[sel] if k == 0 else Gt[sel, k - 1]
        H_pp = rho * (A.T * om) @ A
        H_up = rho * (Jf.T * om) @ A
        H = np.block([[H_uu, H_up], [H_up.T, H_pp]])
        g = np.concatenate([g_u, A.T @ (om * (rho * phi + lay.kap * self.Gam[lay.pj]))])
        dpp = np.diag(H_pp)
        return H, g, np.concatenate([np.ones(nu), np.where(dpp > 0, dpp, 1.0)])

    def _split(self, step: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """A joint step into (Δu, offset steps s (P,), tilt steps δ (P, 2))."""
        nu, npl = self.lay.uidx.size, self.Gam.size
        s, d = np.zeros(npl), np.zeros((npl, 2))
        for col, (j, k) in enumerate(self.lay.pvars):
            if k == 0:
                s[j] = step[nu + col]
            else:
                d[j, k - 1] = step[nu + col]
        return step[:nu], s, d

    # ----------------------------------------------------------------- one iteration
    def iterate(self) -> tuple[float, int] | None:
        """One ADMM iteration: primal steps (10)–(12) with λ adapted by the gain ratio (``adapt``), then (13).
        Returns (norm of the u step, u parameters on a bound), or None when no step was taken (stationary, or a
        non-finite residual with the fixed λ); the state then stays at the last iterate."""
        lay, opts, cur = self.lay, self.opts, self.point
        u, nu = self.u, lay.uidx.size
        npl = self.Gam.size
        if opts.sweep == "joint":
            H, g, damp = self.joint_system(cur)
            inf = np.full(len(lay.pvars), np.inf)
            lo, hi = np.concatenate([lay.ulo - u, -inf]), np.concatenate([lay.uhi - u, inf])
            base, W_mid, t_mid = cur, self.W, self.t
        else:
            if lay.pvars:
                s = self.w_update(cur, self.lam)
                d = self.gamma_update(cur, s, self.lam)
                W_mid, t_mid = self.W + s[:, None] * self.gamma, self.t + d
                base = lay.evaluate(lay.compose(u, t_mid, W_mid))
            else:
                base, W_mid, t_mid = cur, self.W, self.t
            H, g, _ = self.u_system(base)
            damp, lo, hi = np.ones(nu), lay.ulo - u, lay.uhi - u
        merit = self.lagrangian(base)
        accepted: _Point | None = None
        for _ in range(opts.max_retries + 1):
            step = box_qp(H + np.diag(self.lam * damp), g, lo, hi)
            du, s, d = self._split(step) if opts.sweep == "joint" else (step, np.zeros(npl), np.zeros((npl, 2)))
            u_try = np.clip(u + du, lay.ulo, lay.uhi)
            u_try = np.where(u_try - lay.ulo <= lay.snap, lay.ulo, np.where(lay.uhi - u_try <= lay.snap, lay.uhi, u_try))
            W_try, t_try = W_mid + s[:, None] * self.gamma, t_mid + d
            trial = lay.evaluate(lay.compose(u_try, t_try, W_try))
            if not opts.adapt:  # the paper's fixed λ: every finite sweep is taken
                accepted = trial if trial.finite else None
                break
            predicted = -float(g @ step + 0.5 * step @ (H @ step))
            gain = (merit - self.lagrangian(trial)) / predicted if trial.finite and predicted > 0 else -1.0
            if gain > 0:
                accepted = trial
                self.lam = max(self.lam * max(LAM_SHRINK, 1.0 - (2.0 * gain - 1.0) ** 3), LAM_MIN)
                self.grow = 2.0
                break
            self.lam *= self.grow
            self.grow *= 2.0
            if self.lam > LAM_MAX:
                break
        if accepted is None:
            return None
        snorm = float(np.linalg.norm(u_try - u))
        nheld = int(np.sum((u_try <= lay.ulo) | (u_try >= lay.uhi)))
        self.u, self.t, self.W, self.point = u_try, t_try, W_try, accepted
        self.gamma, _, _, _ = lay.view.problem.plane_normals(accepted.x)
        self.multiplier_update(accepted)
        return snorm, nheld

    def diagnostics(self, held: int) -> dict[str, float]:
        """History extras of the current point: constraint RMS and max |mean Φ_j| (mm), ‖Γ‖, ℒ, parameters on a
        bound, λ for the next sweep."""
        lay = self.lay
        phi, om, _ = self.plane_terms(self.point)
        phi_mm = np.where(lay.eff > 0, phi / np.maximum(lay.eff, 1e-300), 0.0)
        sw = np.bincount(lay.pj, weights=om, minlength=self.Gam.size)
        mean_mm = np.bincount(lay.pj, weights=om * phi_mm, minlength=self.Gam.size) / np.maximum(sw, 1e-300)
        return {
            "constraint_rms": float(np.sqrt(np.mean(phi_mm**2))),
            "constraint_mean": float(np.max(np.abs(mean_mm), initial=0.0)),
            "multiplier_norm": float(np.linalg.norm(self.Gam)),
            "lagrangian": self.lagrangian(self.point),
            "at_bound": float(held),
            "lam": float(self.lam),
        }


def _ampc(view: ScaledView, opts: AMPCOptions, loop: IterationLoop) -> None:
    st = AMPCState.start(view, opts)
    if not st.point.finite:
        loop.stop(STATUS_FAILED, "non-finite residual at the start point")
    loop.push(st.point.x, st.point.cost, **st.diagnostics(0))
    ctol = float(np.sqrt(opts.tol))
    for _ in loop.iterations():
        cost_old = st.point.cost
        moved = st.iterate()
        if moved is None:
            if opts.adapt:
                loop.stop(STATUS_CONVERGED_STEP, "no step lowers the augmented Lagrangian any more")
            else:
                loop.stop(STATUS_FAILED, "non-finite residual; returning the last finite iterate")
            return
        snorm, held = moved
        loop.push(st.point.x, st.point.cost, snorm, **st.diagnostics(held))
        _, _, mean = st.plane_terms(st.point)
        cmax = float(np.max(np.abs(mean), initial=0.0))
        if abs(cost_old - st.point.cost) <= opts.tol * max(cost_old, 1e-300) and cmax <= ctol:
            loop.stop(STATUS_CONVERGED_COST, "relative cost change and mean constraint residual below tol")


solve_ampc = Solver("ampc", AMPCOptions, _ampc, prepare=lambda p: p.decorrelated())
