"""Solver registry: every method shares ``solve(problem, x0=None, *, callback=None, **options) -> SolverResult``.

Method names follow the paper (Table II): M1 PSO, M2 EKF, M3 LM, M4 SA, M5 UKF, M6 LS, M7 PF, M8 AMPC;
M9 = MCS + AMPC is a pipeline (selection, then AMPC), handled by robocal.calibrate.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .base import SolverResult
from .lm import solve_lm

SolverFn = Callable[..., SolverResult]

SOLVERS: dict[str, SolverFn] = {"lm": solve_lm}

PAPER_IDS: dict[str, str] = {
    "M1": "pso", "M2": "ekf", "M3": "lm", "M4": "sa", "M5": "ukf", "M6": "ls", "M7": "pf", "M8": "ampc", "M9": "mcs-ampc",
}


def register(name: str, fn: SolverFn) -> None:
    SOLVERS[name] = fn


def _load_optional() -> None:
    import importlib

    for mod in ("ampc", "baselines"):
        try:
            importlib.import_module(f"{__name__}.{mod}")
        except ModuleNotFoundError as exc:  # a solver module not written yet
            if exc.name != f"{__name__}.{mod}":
                raise


def get_solver(name: str) -> SolverFn:
    """Solver by method name ('lm', 'ampc', ...) or paper id ('M3', ...)."""
    _load_optional()
    key = PAPER_IDS.get(name.upper(), name.lower()) if name else name
    if key == "mcs-ampc":
        key = "ampc"
    if key not in SOLVERS:
        raise ValueError(f"unknown method {name!r}; choose one of {', '.join(sorted(SOLVERS))} or M1..M9")
    return SOLVERS[key]


def available() -> list[str]:
    _load_optional()
    return sorted(SOLVERS)


__all__ = ["SOLVERS", "PAPER_IDS", "get_solver", "register", "available", "SolverResult", "Any"]
