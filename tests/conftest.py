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
