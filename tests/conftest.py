"""Shared fixtures."""

from __future__ import annotations

from robocal.threads import limit_blas_threads

limit_blas_threads()  # before numpy: small dense problems, one BLAS thread is much faster here

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
HSRP = REPO.parent / "shared" / "data" / "HSR-P.xlsx"


@pytest.fixture(scope="session")
def hsrp_path() -> Path:
    """Path to the public HSR-P set; skips when ../shared/data/HSR-P.xlsx is absent."""
    if not HSRP.exists():
        pytest.skip(f"HSR-P data set not found at {HSRP} (it cannot be committed; place it there to run this test)")
    return HSRP


@pytest.fixture()
def root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The app's data root (``ROBOCAL_DATA``) in a fresh temporary folder."""
    d = tmp_path / "data"
    monkeypatch.setenv("ROBOCAL_DATA", str(d))
    return d


@pytest.fixture(scope="session")
def sim_result() -> dict:
    """A real RESULT.json dictionary (JSON types only): the simulated rig (seed 21), calibrated with the kinematics
    corrected — shared by the export and compensation tests (copy it before changing it)."""
    import json

    from robocal.calibrate import CalibrationOptions, calibrate
    from robocal.problem import ProblemConfig
    from robocal.sim import make_rig

    rig = make_rig(seed=21)
    ds, _ = rig.dataset(40, seed=4)
    res = calibrate(ds, rig.nominal, CalibrationOptions(drift="none", anchor="shared",
                                                        config=ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005)))
    assert res["model_selection"]["kinematics"] != "nominal"
    return json.loads(json.dumps(res, default=lambda v: v.tolist() if hasattr(v, "tolist") else list(v)))


@pytest.fixture(scope="session")
def sim_csv(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A small CSV of the simulated rig (seed 0, 20 poses per plane), as an upload's bytes (the app tests;
    tests/test_cli.py has its own, a path)."""
    from robocal.io import write_csv
    from robocal.sim import make_rig

    ds, _ = make_rig(0).dataset(20, seed=11)
    p = tmp_path_factory.mktemp("sim") / "sim.csv"
    write_csv(ds, p)
    return p.read_bytes()


# ------------------------------------------------------------------------------------------ parallel runs (xdist)
# `make test` runs the suite on 3 workers (Makefile: TEST_WORKERS) with ``--dist loadfile --no-loadscope-reorder``:
# each file runs on one worker (its module fixtures are built once, its tests keep their order) and files are
# handed out in collection order, so the longest go first (longest-first keeps the workers busy to the end).
# Measured per-file times
# (`pytest --durations=0`); a file not listed runs after these, in its usual order. Scheduling only: no test
# depends on this order.
LONGEST_FIRST = (  # 2026-12-15, 3 workers, load 4-5 (the e2e file alone is ~150 s: a third of the suite's work)
    "e2e/test_wizard_browser.py",
    "test_session_integrity.py",
    "test_benchmark.py",
    "test_capture_concurrency.py",
    "test_drivers_cli.py",
    "test_app_docker.py",
    "test_app_rig.py",
    "test_drivers_faults.py",
    "test_capture_session.py",
    "test_app_services.py",
    "test_solvers.py",
    "test_engine.py",
    "test_app_results.py",
    "test_app_pages.py",
    "test_app_flow.py",
    "test_drivers_capture.py",
    "test_cli.py",
    "test_cli_reliability.py",
    "test_export.py",
    "test_compensate.py",
    "test_ampc.py",
    "test_sessions.py",
    "test_result.py",
    "test_io_reliability.py",
    "test_capture_screening.py",
    "test_architecture.py",
    "test_mcs_pipeline.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}

    def key(item: pytest.Item) -> int:
        rel = item.path.relative_to(REPO / "tests").as_posix()
        return rank.get(rel, len(rank))

    items.sort(key=key)  # stable: within a file the order is unchanged
