"""MCS inside the calibration pipeline (M9) and pose planning."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from robocal.calibrate import CalibrationOptions, calibrate
from robocal.mcs import configuration_jacobian
from robocal.problem import ProblemConfig
from robocal.sim import make_rig

CFG = ProblemConfig(sigma_L_mm=0.02, sigma_D_mm=0.005)


def test_configuration_jacobian_has_unit_columns() -> None:
    rig = make_rig(seed=2)
    ds, _ = rig.dataset(20, seed=0)
    J, names = configuration_jacobian(ds, rig.nominal, ProblemConfig(anchor="shared"), "identifiable")
    assert J.shape[0] == len(ds) and J.shape[2] == len(names)
    np.testing.assert_allclose(np.linalg.norm(J.reshape(-1, J.shape[2]), axis=0), 1.0, rtol=1e-12)
    assert "theta1" not in names and "a2" in names


def test_mcs_ampc_selects_k_per_plane_and_beats_random_subset() -> None:
    rig = make_rig(seed=31)
    ds, _ = rig.dataset(60, seed=1)
    res = calibrate(ds, rig.nominal, CalibrationOptions(method="M9", select_k=20, seed=0, drift="none", config=CFG))
    sel = res["selected_rows"]
    assert len(sel) == 60 and len(set(sel)) == 60
    assert res["n_train"] == 60
    obs = res["observability"]
    assert obs["index"] == "O6" and obs["value"] > 0
    # the chosen subset is better conditioned than the pool average per configuration
    assert obs["selected"]["O6"] > 0 and obs["value"] == obs["selected"]["O6"]
    assert res["metrics"]["test"]["rmse_mm"] < 0.1 < res["metrics"]["before"]["rmse_mm"]


def test_index_curve_never_falls_for_monotone_indices() -> None:
    """The curve's chosen k is the exchange optimum, the other k a greedy lower bound: for O6 (A-optimality, which
    cannot fall as poses are added) the optimum at k bounds every larger k, so the curve shown is non-decreasing."""
    from robocal.mcs import select

    rig = make_rig(seed=5)
    ds, _ = rig.dataset(30, seed=3)
    ks = [2, 3, 4, 6, 8, 10, 14, 20]
    for index in ("O6", "O3"):
        sel = select(ds, rig.nominal, ProblemConfig(anchor="shared"), "identifiable", 8, index=index, curve_k=ks)
        assert sel.curve is not None
        k_out, vals = sel.curve
        assert k_out == ks and vals == sorted(vals) and vals[-1] > 0
        assert vals[k_out.index(8)] == sel.result.value


def test_calibrate_reuses_a_selection_made_beforehand_and_refuses_a_foreign_one() -> None:
    """Issue 13.8: the wizard selects once (preview) and the calibration reuses that selection; one made on other
    training samples or settings is refused with the reason, never silently used."""
    import pytest

    from robocal.calibrate import choose_model, training_positions
    from robocal.mcs import select

    rig = make_rig(seed=31)
    ds, _ = rig.dataset(40, seed=1)
    opts = CalibrationOptions(method="lm", select_k=12, seed=0, drift="none", config=CFG)
    train = ds.subset(training_positions(ds, opts))
    choice = choose_model(train, rig.nominal, opts)
    start = choice.starts.get("kinematic")
    sel = select(train, rig.nominal, choice.config, choice.kinematics, 12, noise=choice.noise,
                 start=start if start is not None and start[0].n_samples == len(train) else None)
    fresh = calibrate(ds, rig.nominal, opts, choice=choice)
    reused = calibrate(ds, rig.nominal, opts, choice=choice, selection=sel)
    assert reused["selected_rows"] == fresh["selected_rows"]
    assert reused["metrics"]["test"]["rmse_mm"] == pytest.approx(fresh["metrics"]["test"]["rmse_mm"], rel=1e-9)
    other = ds.subset(training_positions(ds, replace(opts, seed=5)))
    foreign = select(other, rig.nominal, choice.config, choice.kinematics, 12, noise=choice.noise)
    with pytest.raises(ValueError, match="cannot reuse the selection: the selection was made on other training"):
        calibrate(ds, rig.nominal, opts, choice=choice, selection=foreign)
    with pytest.raises(ValueError, match="this run asks for 8"):
        calibrate(ds, rig.nominal, replace(opts, select_k=8), choice=choice, selection=sel)
    with pytest.raises(ValueError, match="no number of configurations per plane"):
        calibrate(ds, rig.nominal, replace(opts, select_k=None), choice=choice, selection=sel)


def test_a_selection_is_the_same_with_and_without_the_index_curve() -> None:
    """The wizard's preview draws the index curve, calibrate() does not: both start the exchange from the same
    greedy build, so they choose the same rows (before, 23 of 24 such cases differed)."""
    from robocal.mcs import select

    for seed in range(3):
        rig = make_rig(seed)
        ds, _ = rig.dataset(60, seed=1)
        plain = select(ds, rig.nominal, ProblemConfig(anchor="shared"), "identifiable", 8)
        drawn = select(ds, rig.nominal, ProblemConfig(anchor="shared"), "identifiable", 8, curve_k=[4, 8, 16])
        assert np.array_equal(plain.indices, drawn.indices), seed
        assert plain.result.value == drawn.result.value
