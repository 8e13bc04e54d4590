"""Calibration set-up: methods in words, the options and the runs of a job."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from robocal import report as rpt
from robocal.calibrate import CalibrationOptions
from robocal.problem import ProblemConfig
from robocal.solvers import available

from ..state import (
    DEFAULT_METHOD,
    WizardState,
)


# --------------------------------------------------------------------------------------- calibration set-up
def methods() -> list[str]:
    """Registered solver names, the default (AMPC, else LM) first."""
    names = available()
    first = DEFAULT_METHOD if DEFAULT_METHOD in names else "lm"
    return [first] + [m for m in names if m != first]


METHOD_WORDS = {
    "ampc": "adaptive multi-plane constraint fit (recommended)",
    "lm": "Levenberg–Marquardt least squares",
    "ls": "iterated linear least squares",
    "ekf": "extended Kalman filter",
    "ukf": "unscented Kalman filter",
    "pf": "particle filter",
    "pso": "particle swarm search",
    "sa": "simulated annealing search",
}
METHOD_HELP = ("How the final fit is solved. AMPC (the paper's method M8: ADMM with the plane constraints) is the "
               "default; LM is plain damped least squares; the Kalman, particle and search methods are the paper's "
               "baselines (M1–M7), slower and kept for comparison.")


def method_label(name: str) -> str:
    return rpt.method_label(name)


def method_choice_label(name: str) -> str:
    """The method in the method picker: ``AMPC — adaptive multi-plane constraint fit (recommended)`` (the code
    first: it names the run)."""
    words = METHOD_WORDS.get(name)
    return f"{name.upper()} — {words}" if words else name.upper()


def resolve_method(name: str) -> str:
    """``name`` if registered, else the default fallback (ampc → lm)."""
    names = available()
    return name if name in names else methods()[0]


def build_options(state: WizardState, method: str, select: bool | None = None) -> CalibrationOptions:
    """CalibrationOptions from the wizard state (sensor noise → ProblemConfig; MCS when enabled)."""
    use_sel = state.select_enabled if select is None else select
    cfg = ProblemConfig(sigma_L_mm=state.sigma_L_mm, sigma_D_mm=state.sigma_D_mm)
    return CalibrationOptions(
        method=method, anchor=state.anchor, drift="auto", kinematics=state.kinematics,
        test_fraction=state.test_fraction, seed=state.seed, select_k=state.select_k if use_sel else None,
        index=state.select_index, selector=state.selector, config=cfg,
    )


def run_name(method: str, state: WizardState) -> str:
    """The base name of a run (the worker makes it unique: ``ampc``, ``ampc-2``…)."""
    return f"{method}-mcs" if state.select_enabled else method


def run_specs(state: WizardState, exclude_outliers: bool = False) -> list[Any]:
    """The runs one click starts: the chosen method (with MCS when enabled), the comparison methods, and — when
    MCS selects from samples already recorded — the same method on all samples, so the Results page can say what
    the selection cost or gained. ``exclude_outliers``: leave the flagged gross glitches out and refit."""
    from ..worker import RunSpec

    chosen = resolve_method(state.method)
    names = methods()
    out = [RunSpec(run_name(chosen, state), replace(build_options(state, chosen), exclude_outliers=exclude_outliers))]
    if state.select_enabled:
        out.append(RunSpec(chosen, replace(build_options(state, chosen, select=False),
                                           exclude_outliers=exclude_outliers), role="all samples"))
    for m in state.compare:
        if m != chosen and m in names:
            out.append(RunSpec(run_name(m, state), replace(build_options(state, m), exclude_outliers=exclude_outliers),
                               role="compare"))
    return out
