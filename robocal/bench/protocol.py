"""The benchmark protocol: datasets H<k>, the per-plane draw and split, methods M1–M9 and the options of a run.

Section IV.A, our reading:

* D'_j: ``per_plane`` (200) random samples of plane j, drawn per repeat; H1 = D'1, H2 = D'1–2, H3 = D'1–3
  (H_k = the first k planes of the file, in file order). The draw and the split are
  :func:`robocal.calibrate.split_indices` with ``seed = repeat``, so D'1 is the same sample set in H1, H2 and
  H3 of one repeat.
* Train/test split per plane: ``train_fraction`` (0.8) for training. The paper writes "2:8"; training on 20 %
  and testing on 80 % contradicts M9 selecting 100 configurations per plane of the training set, so we read it
  as 8:2 (train:test).
* One model choice (:func:`robocal.calibrate.choose_model` on the training split: anchor grouping, drift,
  kinematic subset) per (dataset, repeat), shared by every method, so the methods differ only in the solver.
* M9 = MCS (``select_k`` configurations per plane of the training set) + AMPC
  (:func:`robocal.solvers.resolve_method`).
* 'Before' = nominal kinematics with the sensor set-up fitted on the same training split.
* Scores: the cable-length residual on every held-out row (``metrics.test_all`` of the calibration result, glitch
  rows included, as the paper's protocol scores them); the score without the flagged glitches
  (``metrics.test``) is kept in each record too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

from ..kinematics import DEFAULT_ROBOT

if TYPE_CHECKING:
    from ..calibrate import CalibrationOptions

# robocal.calibrate and robocal.solvers are imported where they are used: building the ``robocal`` command line
# imports this module for its defaults, and every command pays for what is imported here.

PAPER_METHODS: tuple[str, ...] = ("M1", "M2", "M3", "M4", "M5", "M6", "M7", "M8", "M9")
PAPER_DATASETS: tuple[str, ...] = ("H1", "H2", "H3")
METRICS: tuple[str, ...] = ("rmse_mm", "mean_mm", "max_mm")
FIGURES: tuple[str, ...] = ("fig2", "fig3", "fig4", "fig5")
# the calibration result's metrics block the paper tables are scored on (all held-out rows)
SCORED_ON = "test_all"


@dataclass(frozen=True)
class MethodSpec:
    """One benchmarked method: ``id`` as reported (M1..M9 or a registry name), the registry ``solver`` name,
    and ``select_k`` (MCS configurations per plane, only for M9)."""

    id: str
    solver: str
    select_k: int | None = None


def dataset_planes(name: str) -> int | None:
    """'H3' → 3 (first three planes); None if not of the form H<k>, k ≥ 1."""
    if len(name) >= 2 and name[0] in "Hh" and name[1:].isdigit() and int(name[1:]) >= 1:
        return int(name[1:])
    return None


@dataclass(frozen=True)
class BenchmarkOptions:
    """Everything that decides a benchmark run (``robocal benchmark`` flags map onto these)."""

    data: str
    out: str = "benchmark-out"
    datasets: tuple[str, ...] = PAPER_DATASETS
    methods: tuple[str, ...] = PAPER_METHODS
    repeats: int = 10
    train_fraction: float = 0.8
    per_plane: int = 200
    select_k: int = 100
    jobs: int = 2
    drift: str = "auto"
    kinematics: str = "auto"
    anchor: str = "auto"
    robot: str = DEFAULT_ROBOT
    exclude_outliers: bool = True
    figures: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        if not (0.0 < self.train_fraction < 1.0):
            raise ValueError(f"--train-fraction must be between 0 and 1 (exclusive), got {self.train_fraction}")
        if self.repeats < 1:
            raise ValueError(f"--repeats must be at least 1, got {self.repeats}")
        if self.jobs < 1:
            raise ValueError(f"--jobs must be at least 1, got {self.jobs}")
        if self.per_plane < 10:
            raise ValueError(f"--per-plane must be at least 10, got {self.per_plane}")
        if self.select_k < 1:
            raise ValueError(f"--select-k must be at least 1, got {self.select_k}")
        if not self.datasets:
            raise ValueError("--datasets: give at least one of H1, H2, H3")
        for name in self.datasets:
            if dataset_planes(name) is None:
                raise ValueError(f"--datasets: {name!r} is not a dataset name; use H1, H2, H3 (H<k> = first k planes)")
        if len(set(self.datasets)) != len(self.datasets):
            raise ValueError(f"--datasets: duplicate names in {','.join(self.datasets)}")
        if not self.methods:
            raise ValueError("--methods: give at least one method")
        # the calibration options validate drift / kinematics / anchor
        self.calibration_options(MethodSpec("M3", "lm"), 0)

    def calibration_options(self, spec: MethodSpec, repeat: int) -> CalibrationOptions:
        """The calibration options of one fit of ``spec`` in ``repeat`` (seed = repeat, also the solver's seed
        for the stochastic solvers)."""
        from ..calibrate import CalibrationOptions
        from ..problem import ProblemConfig
        from ..solvers import SOLVERS

        seed = {"seed": repeat} if "seed" in SOLVERS[spec.solver].options.names() else {}
        return CalibrationOptions(method=spec.solver, anchor=self.anchor, drift=self.drift, kinematics=self.kinematics,
                                  test_fraction=1.0 - self.train_fraction, seed=repeat, per_plane=self.per_plane,
                                  select_k=spec.select_k, solver_options=seed, refit_all=False,
                                  config=ProblemConfig(tilts=False))  # the paper's model: its 24 DH parameters

    def sorted_datasets(self) -> list[str]:
        """The datasets, smallest first (H1, H2, H3)."""
        return sorted(self.datasets, key=lambda n: (dataset_planes(n) or 0, n))

    def argv(self) -> list[str]:
        """The ``robocal benchmark`` flags of these options (defaults left out, except --out and --jobs)."""
        defaults = {f.name: f.default for f in fields(BenchmarkOptions)}
        argv = ["--data", self.data]
        pairs = (("datasets", "--datasets"), ("methods", "--methods"), ("repeats", "--repeats"), ("out", "--out"),
                 ("train_fraction", "--train-fraction"), ("jobs", "--jobs"), ("drift", "--drift"),
                 ("kinematics", "--kinematics"), ("anchor", "--anchor"), ("per_plane", "--per-plane"),
                 ("select_k", "--select-k"), ("robot", "--robot"))
        for attr, flag in pairs:
            v = getattr(self, attr)
            if attr in ("out", "jobs") or v != defaults[attr]:
                argv += [flag, ",".join(v) if isinstance(v, tuple) else str(v)]
        if not self.exclude_outliers:
            argv.append("--keep-outliers")
        return argv


def resolve_methods(names: Sequence[str], select_k: int = 100) -> list[MethodSpec]:
    """Method specs for ``names`` (M1..M9, 'mcs-ampc' or registry names, any case), each once, in the given order.

    A name and its paper id are the same method ('lm' is M3). ValueError '--methods: unknown method ...' for a
    name :func:`robocal.solvers.resolve_method` does not know.
    """
    from ..solvers import MCS_AMPC, PAPER_IDS, resolve_method

    paper_id_of = {solver: mid for mid, solver in PAPER_IDS.items()}
    specs: list[MethodSpec] = []
    seen: set[str] = set()
    for raw in names:
        name = raw.strip()
        if not name:
            continue
        try:
            solver, needs_selection = resolve_method(name)
        except ValueError as exc:
            raise ValueError(f"--methods: {exc}") from None
        key = MCS_AMPC if needs_selection else solver
        mid = paper_id_of.get(key, key)
        if mid in seen:
            continue
        seen.add(mid)
        specs.append(MethodSpec(mid, solver, select_k if needs_selection else None))
    return specs


def options_dict(opts: BenchmarkOptions) -> dict[str, Any]:
    """The options as JSON values (tuples as lists), for meta.json."""
    return {f.name: list(v) if isinstance(v := getattr(opts, f.name), tuple) else v for f in fields(opts)}
