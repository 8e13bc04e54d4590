"""Which parameters the data can determine, and why not the others.

On the column-scaled stacked Jacobian of the data rows (priors excluded), parameters are taken in priority
order (set-up first: anchors, offsets, planes, drift; then the DH lengths, then angles) and each is kept only if
its column adds a direction the kept ones do not span (Gram–Schmidt with a relative tolerance). A parameter
that adds nothing is exactly dependent: it stays at nominal and is reported with the kept parameters it cannot
be separated from. Weakly determined ones (relative new direction below ``weak_tol``) are kept, held by the
prior, and reported. SVD of the same matrix gives the condition number and predicted standard deviations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .kinematics import N_KIN
from .problem import CalibrationProblem
from .render import Column, Table, md_table

FloatArray = NDArray[np.float64]

EXACT_TOL = 1e-6
WEAK_TOL = 1e-3
TWIN_COS = 0.999


@dataclass(frozen=True)
class ParameterVerdict:
    name: str
    status: str  # "identifiable" | "weak" | "fixed"
    reason: str
    independence: float  # relative norm of the column part not spanned by higher-priority columns
    partners: tuple[tuple[str, float], ...] = ()  # kept parameters with the most similar effect: (name, |cos|)

    @property
    def twin(self) -> str | None:
        """The kept parameter whose effect this one's repeats exactly (|cos| ≥ 0.999), e.g. d2 for d3 when joints
        2 and 3 are parallel: it absorbs this one's error."""
        return next((n for n, c in self.partners if c >= TWIN_COS), None)

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "status": self.status, "reason": self.reason, "independence": self.independence}


@dataclass(frozen=True)
class IdentifiabilityReport:
    free: NDArray[np.bool_]  # (n_params,) mask after fixing the dependent ones
    verdicts: tuple[ParameterVerdict, ...]
    singular_values: FloatArray
    condition: float
    predicted_std: FloatArray  # (n_params,) natural units, inf where fixed; from data noise only

    @property
    def fixed(self) -> list[ParameterVerdict]:
        return [v for v in self.verdicts if v.status == "fixed"]

    @property
    def weak(self) -> list[ParameterVerdict]:
        return [v for v in self.verdicts if v.status == "weak"]

    def markdown(self) -> str:
        """The ``report_markdown`` of RESULT.json: the counts and condition number, then the parameters that are
        not identifiable with their reasons."""
        table = Table((Column("parameter"), Column("status"), Column("reason")),
                      tuple((v.name, v.status, v.reason) for v in self.verdicts if v.status != "identifiable"))
        head = (
            f"{sum(v.status == 'identifiable' for v in self.verdicts)} parameters identifiable, "
            f"{len(self.weak)} weakly determined (held near nominal by the prior), {len(self.fixed)} fixed at nominal. "
            f"Condition number of the scaled Jacobian: {self.condition:.3g}."
        )
        return head + "\n\n" + md_table(table)


def _priority(problem: CalibrationProblem) -> list[int]:
    n = problem.n_params
    setup = [i for i in range(N_KIN, n)]
    lengths = [i for i in range(N_KIN) if problem.units[i] == "mm"]
    angles = [i for i in range(N_KIN) if problem.units[i] == "deg"]
    return setup + lengths + angles


def _explain(name: str, partners: list[str], independence: float, zero: bool) -> str:
    if zero:
        return f"{name} has no effect on any measurement in this data (e.g. a rotation about the tool axis with the TCP on it)"
    who = ", ".join(partners) if partners else "the other parameters"
    if independence < EXACT_TOL:
        return f"{name} cannot be separated from {who}: changing it is exactly compensated by them, so it stays at nominal"
    return f"{name} is barely distinguishable from {who} in this data; it is held near nominal by the prior"


def _partners(problem: CalibrationProblem, Jd: FloatArray, norms: FloatArray, kept: list[int],
              col: FloatArray) -> list[tuple[str, float]]:
    """The kept parameters whose effect looks most like this column (largest |cosine|), at most three."""
    if not kept:
        return []
    cos = np.abs(col @ (Jd[:, kept] / norms[kept]))
    top = np.argsort(-cos)[:3]
    return [(problem.names[kept[t]], float(cos[t])) for t in top if cos[t] > 0.05]


def analyse(problem: CalibrationProblem, x: FloatArray, exact_tol: float = EXACT_TOL,
            weak_tol: float = WEAK_TOL, fix_weak: bool = False) -> IdentifiabilityReport:
    """Identifiability of the currently free parameters of ``problem`` at ``x``."""
    _, J = problem.residual_and_jacobian(x)
    Jd = J[: problem.data_rows]
    if Jd.shape[0] > Jd.shape[1]:
        # everything below is inner products of Jacobian columns (norms, projections, cosines, singular values):
        # the same on R of Jd = QR (p × p, Householder: stable), and p instead of the rows long
        Jd = np.asarray(np.linalg.qr(Jd, mode="r"), dtype=float)
    cand = [i for i in _priority(problem) if problem.free[i]]
    norms = np.linalg.norm(Jd, axis=0)
    kept: list[int] = []
    Q = np.zeros((Jd.shape[0], 0))
    verdict: dict[int, ParameterVerdict] = {}
    for i in cand:
        name = problem.names[i]
        if norms[i] < 1e-12:
            verdict[i] = ParameterVerdict(name, "fixed", _explain(name, [], 0.0, True), 0.0)
            continue
        col = Jd[:, i] / norms[i]
        resid = col - Q @ (Q.T @ col)
        resid = resid - Q @ (Q.T @ resid)  # re-orthogonalise
        ind = float(np.linalg.norm(resid))
        if ind < exact_tol or (fix_weak and ind < weak_tol):
            partners = _partners(problem, Jd, norms, kept, col)
            verdict[i] = ParameterVerdict(name, "fixed", _explain(name, [n for n, _ in partners], ind, False), ind,
                                          tuple(partners))
            continue
        kept.append(i)
        Q = np.column_stack([Q, resid / ind])
        if ind < weak_tol:
            partners = _partners(problem, Jd, norms, kept[:-1], col)
            verdict[i] = ParameterVerdict(name, "weak", _explain(name, [n for n, _ in partners], ind, False), ind,
                                          tuple(partners))
        else:
            verdict[i] = ParameterVerdict(name, "identifiable", "", ind)
    free = np.zeros(problem.n_params, dtype=bool)
    free[kept] = True
    Js = Jd[:, kept] / norms[kept]
    sv = np.linalg.svd(Js, compute_uv=False) if kept else np.zeros(0)
    cond = float(sv[0] / sv[-1]) if sv.size and sv[-1] > 0 else float("inf")
    std = np.full(problem.n_params, np.inf)
    if kept:
        try:
            cov = np.linalg.inv(Jd[:, kept].T @ Jd[:, kept])
            std[kept] = np.sqrt(np.maximum(np.diag(cov), 0.0))
        except np.linalg.LinAlgError:
            pass
    order = [i for i in range(problem.n_params) if i in verdict]
    return IdentifiabilityReport(free=free, verdicts=tuple(verdict[i] for i in order), singular_values=sv,
                                 condition=cond, predicted_std=std)


def posterior_std(problem: CalibrationProblem, x: FloatArray) -> FloatArray:
    """Standard deviations (natural units) of the free parameters from the full weighted Jacobian (priors
    included), scaled by the a-posteriori residual variance; inf for fixed parameters."""
    r, J = problem.residual_and_jacobian(x)
    idx = np.flatnonzero(problem.free)
    Jf = J[:, idx]
    dof = max(problem.data_rows - idx.size, 1)
    s2 = float(np.sum(r[: problem.data_rows] ** 2) / dof)
    std = np.full(problem.n_params, np.inf)
    try:
        cov = np.linalg.pinv(Jf.T @ Jf) * max(s2, 1e-30)
        std[idx] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        pass
    return std
