"""Solver registry: every method shares ``solve(problem, x0=None, *, callback=None, **options) -> SolverResult``.

Method names follow the paper (Table II): M1 PSO, M2 EKF, M3 LM, M4 SA, M5 UKF, M6 LS, M7 PF, M8 AMPC, and
M9 = MCS + AMPC — not a solver but pose selection followed by the ``ampc`` solver, so :func:`get_solver` refuses
it and :func:`resolve_method` says what it needs.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .ampc import solve_ampc
from .base import SolverResult
from .kalman import solve_ekf, solve_ukf
from .lm import solve_lm
from .loop import Solver
from .ls import solve_ls
from .pf import solve_pf
from .pso import solve_pso
from .sa import solve_sa

SolverFn = Callable[..., SolverResult]

SOLVERS: dict[str, Solver[Any]] = {
    s.name: s for s in (solve_pso, solve_ekf, solve_lm, solve_sa, solve_ukf, solve_ls, solve_pf, solve_ampc)
}

MCS_AMPC = "mcs-ampc"

PAPER_IDS: dict[str, str] = {
    "M1": "pso", "M2": "ekf", "M3": "lm", "M4": "sa", "M5": "ukf", "M6": "ls", "M7": "pf", "M8": "ampc", "M9": MCS_AMPC,
}


def resolve_method(name: str) -> tuple[str, bool]:
    """(solver name, needs_selection) of a method: a solver name ('lm', 'ampc', ...), a paper id M1..M9 (any
    case) or 'mcs-ampc'. M9 and 'mcs-ampc' are ('ampc', True): pose selection (MCS), then AMPC; every other
    method is (its solver, False). ValueError naming the choices for anything else."""
    key = str(name).strip()
    key = PAPER_IDS.get(key.upper(), key.lower())
    if key == MCS_AMPC:
        return "ampc", True
    if key not in SOLVERS:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(sorted(SOLVERS))}, {MCS_AMPC} or M1..M9")
    return key, False


def get_solver(name: str) -> SolverFn:
    """Solver by method name ('lm', 'ampc', ...) or paper id ('M3', ...). M9 / 'mcs-ampc' is refused: it is a
    pipeline (selection, then a solver); see :func:`resolve_method`."""
    key, needs_selection = resolve_method(name)
    if needs_selection:
        raise ValueError(f"method {name!r} is MCS + AMPC (pose selection, then the 'ampc' solver), not a solver; "
                         f"resolve_method({name!r}) gives ('ampc', True)")
    return SOLVERS[key]


def available() -> list[str]:
    """Registered solver names, sorted."""
    return sorted(SOLVERS)


__all__ = ["MCS_AMPC", "PAPER_IDS", "SOLVERS", "Solver", "SolverFn", "SolverResult", "available", "get_solver",
           "resolve_method"]
