"""Solver options: one frozen dataclass per solver, built from the keyword options of the call.

Every solver's options derive from :class:`SolverOptions` (``max_iter``, ``loss``, ``f_scale``, ``seed``: the
pipeline passes ``loss`` and ``f_scale`` to every method). An unknown key is rejected, as SciPy's ``minimize``
does, with one line naming the solver and the valid options; an invalid value with one line naming the option,
what it must be, and the value given.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, Self

import numpy as np

LOSSES = ("linear", "huber", "soft_l1")


def _real(v: object) -> float | None:
    """v as a float if it is a real number (not a bool), else None."""
    return float(v) if isinstance(v, Real) and not isinstance(v, bool) else None


def check_positive(name: str, v: object) -> None:
    f = _real(v)
    if f is None or not (np.isfinite(f) and f > 0):
        raise ValueError(f"{name} must be a positive number, got {v!r}")


def check_non_negative(name: str, v: object) -> None:
    f = _real(v)
    if f is None or not (np.isfinite(f) and f >= 0):
        raise ValueError(f"{name} must be a non-negative number, got {v!r}")


def check_number(name: str, v: object) -> None:
    f = _real(v)
    if f is None or not np.isfinite(f):
        raise ValueError(f"{name} must be a finite number, got {v!r}")


def check_at_least(name: str, v: object, minimum: float) -> None:
    f = _real(v)
    if f is None or not (np.isfinite(f) and f >= minimum):
        raise ValueError(f"{name} must be a number of at least {minimum:g}, got {v!r}")


def check_open_interval(name: str, v: object, lo: float, hi: float) -> None:
    f = _real(v)
    if f is None or not lo < f < hi:
        raise ValueError(f"{name} must be between {lo:g} and {hi:g} (exclusive), got {v!r}")


def check_int(name: str, v: object, minimum: int) -> None:
    """An integer (or an integral float, as JSON may give) of at least ``minimum``."""
    f = _real(v)
    if f is None or not (f.is_integer() and f >= minimum) or (not isinstance(v, Integral | float)):
        raise ValueError(f"{name} must be an integer of at least {minimum}, got {v!r}")


def check_one_of(name: str, v: object, choices: Sequence[str]) -> None:
    if v not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}, got {v!r}")


def check_loss(loss: object, f_scale: object) -> None:
    """The robust loss of every solver (robocal.solvers.common.robust_rows)."""
    check_one_of("loss", loss, LOSSES)
    check_positive("f_scale", f_scale)


@dataclass(frozen=True)
class SolverOptions:
    """Options every solver takes.

    ``max_iter``: iteration limit (what an iteration is depends on the solver; reaching it is status 0, not an
    error). ``loss`` (linear, huber, soft_l1) and ``f_scale`` (mm-free: in units of the weighted residual, i.e.
    sensor σ): robust loss on the data rows (prior rows stay quadratic); every solver applies it — the gradient
    solvers and the Kalman filters as per-row IRLS weights, the population methods through the robust cost or
    likelihood. ``seed``: random seed of the stochastic solvers (pso, sa, pf); the deterministic ones accept and
    ignore it, so one seed can be passed to any method. ``block_rms``: record the unweighted RMS of each data
    block in every history entry (the live plot, RESULT.json ``history``); internal fits whose history nobody
    reads (the model choice's candidates) turn it off and save a residual evaluation per iteration.
    """

    max_iter: int = 100
    loss: str = "linear"
    f_scale: float = 3.0
    seed: int | None = 0
    block_rms: bool = True

    def __post_init__(self) -> None:
        self.validate()
        for f in dataclasses.fields(self):  # integral floats (JSON, CLI) become ints
            v = getattr(self, f.name)
            if f.type in ("int", "int | None") and isinstance(v, float):
                object.__setattr__(self, f.name, int(v))

    def validate(self) -> None:
        """Raise ValueError naming the first invalid option (subclasses extend it)."""
        check_int("max_iter", self.max_iter, 1)
        check_loss(self.loss, self.f_scale)
        if self.seed is not None:
            check_int("seed", self.seed, 0)
        if not isinstance(self.block_rms, bool):
            raise ValueError(f"block_rms must be true or false, got {self.block_rms!r}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Valid option names, sorted."""
        return tuple(sorted(f.name for f in dataclasses.fields(cls)))

    @classmethod
    def parse(cls, solver: str, options: Mapping[str, Any]) -> Self:
        """Options of ``solver`` from the keyword options of a call; ValueError '<solver>: ...' on an unknown key
        or an invalid value."""
        valid = cls.names()
        unknown = [k for k in options if k not in valid]
        if unknown:
            keys = ", ".join(repr(k) for k in unknown)
            raise ValueError(f"{solver}: unknown option{'s' if len(unknown) > 1 else ''} {keys} "
                             f"(valid: {', '.join(valid)})")
        try:
            return cls(**options)
        except ValueError as exc:
            raise ValueError(f"{solver}: {exc}") from None


@dataclass(frozen=True)
class ToleranceOptions(SolverOptions):
    """Stopping tolerances of the Gauss–Newton type solvers (LM, LS): relative cost decrease ``ftol``, relative
    scaled step ``xtol``, projected gradient ``gtol``."""

    ftol: float = 1e-9
    xtol: float = 1e-9
    gtol: float = 1e-10

    def validate(self) -> None:
        super().validate()
        for name in ("ftol", "xtol", "gtol"):
            check_non_negative(name, getattr(self, name))
