"""What a technician sees in the Rerun viewer (issue 13.9): plane patches where the points are, before and after a
fit; TCPs coloured by the final run's cable residual with the scale stated; a blueprint with plain view names."""

from __future__ import annotations

import functools
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_recorder import read_rrd

from robocal.calibrate import CalibrationOptions, calibrate
from robocal.data import Dataset
from robocal.jsonutil import jsonable
from robocal.sim import SimRig, make_rig
from sessions import calibration_io, store
from sessions.recorder import Recorder

OPTS = CalibrationOptions(kinematics="identifiable", drift="none", anchor="shared")


@functools.cache
def _rig() -> tuple[SimRig, Dataset, dict[str, Any]]:
    rig = make_rig(seed=3, clean=True)
    ds, _ = rig.dataset(15, seed=2)
    res: dict[str, Any] = jsonable(calibrate(ds, rig.nominal, OPTS))
    return rig, ds, res


def _patch_plane(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normal and a point of a logged quad (4,3)."""
    n = np.cross(corners[1] - corners[0], corners[3] - corners[0])
    return n / np.linalg.norm(n), corners[0]


def _covered(corners: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(M,) whether each point projects inside the quad (a rectangle: corners 0→1 and 0→3 are its sides)."""
    u, v = corners[1] - corners[0], corners[3] - corners[0]
    a = (pts - corners[0]) @ u / (u @ u)
    b = (pts - corners[0]) @ v / (v @ v)
    return np.asarray((a >= 0) & (a <= 1) & (b >= 0) & (b <= 1))


def _static_points(e: dict[str, Any], entity: str) -> np.ndarray:
    return np.array(e[entity]["static"]["Points3D:positions"], dtype=float)


def test_fitted_planes_lie_on_their_points_cli_path(tmp_path: Path) -> None:
    """The CLI route (``robocal calibrate --session-dir``): the run's fitted plane patches pass through that
    plane's dial contact points in the calibrated frame (mean |distance| ≤ 0.5 mm on the simulated rig; the
    TCP stands D·|n·z| ≤ the dial stroke above it) and cover their projection."""
    rig, ds, res = _rig()
    session, rec = calibration_io.open_for_calibration(tmp_path / "s", rig.nominal, ds)
    assert rec is not None
    calibration_io.save_calibration(session, rec, "lm", res)
    rec.close()
    e = read_rrd(session.recording_path)
    labels = store.samples_dataset(session).plane
    contact = _static_points(e, "world/calibrated/lm/contact")
    tcp = _static_points(e, "world/calibrated/lm/tcp")
    assert len(contact) == len(tcp) == len(ds)
    for p in res["planes"]:
        ent = e[f"world/calibrated/lm/planes/{p['label']}"]["static"]
        corners = np.array(ent["Mesh3D:vertex_positions"], dtype=float)
        n, c0 = _patch_plane(corners)
        mine = labels == p["label"]
        d = (contact[mine] - c0) @ n
        assert np.mean(np.abs(d)) <= 0.5, (p["label"], np.mean(np.abs(d)))
        assert np.max(np.abs((tcp[mine] - c0) @ n)) <= rig.stroke_mm[1] + 1.0
        assert _covered(corners, contact[mine]).all()
        assert ent["LineStrips3D:labels"] == [f"{p['label']} (fitted, run lm)"]


def test_setup_planes_without_offset_go_through_the_points(tmp_path: Path) -> None:
    """The app route: planes entered by tilt only (no offset) were drawn through the origin, ~0.7–1.7 m away from
    the points; now each goes through its points' centroid with the given normal, labelled as not yet fitted;
    after a run the fitted planes are drawn too."""
    rig, ds, res = _rig()
    planes = [{"label": pl.label, "normal": list(pl.normal)} for pl in rig.planes]  # orientation only
    s = store.create_session(tmp_path, session_id="app-1", robot=rig.nominal, planes=planes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with Recorder(s) as rec:
            rec.log_samples(ds, indices=np.arange(len(ds)))
    e = read_rrd(s.recording_path)
    tcp = np.array([r["Points3D:positions"][0] for r in e["world/tcp"]["rows"]])
    for pl in rig.planes:  # the TCPs stand at most a dial stroke off the patch (were 0.7–1.7 m)
        corners = np.array(e[f"world/planes/{pl.label}"]["static"]["Mesh3D:vertex_positions"], dtype=float)
        n, c0 = _patch_plane(corners)
        assert np.mean(np.abs((tcp[ds.plane == pl.label] - c0) @ n)) <= rig.stroke_mm[1] + 3.0
    contact = np.array([r["Points3D:positions"][0] for r in e["world/contact"]["rows"]])
    for pl in rig.planes:
        ent = e[f"world/planes/{pl.label}"]["static"]
        corners = np.array(ent["Mesh3D:vertex_positions"], dtype=float)
        n, c0 = _patch_plane(corners)
        np.testing.assert_allclose(abs(n @ pl.normal), 1.0, atol=1e-9)  # the given orientation
        mine = ds.plane == pl.label
        assert abs(np.mean((contact[mine] - c0) @ n)) < 1e-3  # through the centroid (float32 in the file)
        assert np.mean(np.abs((contact[mine] - c0) @ n)) <= 3.0  # nominal kinematics, true plane orientation
        assert _covered(corners, contact[mine]).all()
        assert ent["LineStrips3D:labels"] == [f"{pl.label} (nominal orientation, not yet fitted)"]
    # the app rebuilds the recording with the run's result (the manifest keeps the entered planes)
    store.save_result(s, "ampc", res)
    with Recorder(s) as rec:
        rec.log_samples(ds, indices=np.arange(len(ds)))
        rec.log_result("ampc", store.load_result(s, "ampc"))
    e = read_rrd(s.recording_path)
    contact = _static_points(e, "world/calibrated/ampc/contact")
    for pl in rig.planes:
        corners = np.array(e[f"world/calibrated/ampc/planes/{pl.label}"]["static"]["Mesh3D:vertex_positions"])
        n, c0 = _patch_plane(corners)
        assert np.mean(np.abs((contact[ds.plane == pl.label] - c0) @ n)) <= 0.5


def test_final_run_points_coloured_by_residual(tmp_path: Path) -> None:
    """The calibrated TCPs carry the run's cable residual as colour (largest |residual| at the extreme colour) and
    as label; the colour scale document states the range."""
    from sessions.recording_layout import NOT_EVALUATED, RESIDUAL_NEG, RESIDUAL_POS

    rig, ds, res = _rig()
    s = store.create_session(tmp_path, session_id="col-1", robot=rig.nominal, planes=res["planes"])
    store.save_result(s, "lm", res)
    with Recorder(s) as rec:
        rec.log_samples(ds, indices=np.arange(len(ds)))
        rec.log_result("lm", res)
    e = read_rrd(s.recording_path)
    colors = np.array(e["world/calibrated/lm/tcp"]["static"]["Points3D:colors"], dtype=np.uint32)
    rgb = np.stack([(colors >> 24) & 255, (colors >> 16) & 255, (colors >> 8) & 255], axis=1)
    after = np.array(res["residuals"]["after_mm"], dtype=float)
    rows = res["test_rows"] if res["residuals"]["evaluated_on"] == "test" else res["train_rows"]
    idx = np.array([r["row"] for r in rows]) - 1
    k = int(np.argmax(np.abs(after)))
    np.testing.assert_array_equal(rgb[idx[k]], RESIDUAL_POS if after[k] > 0 else RESIDUAL_NEG)
    others = np.setdiff1d(np.arange(len(ds)), idx)
    assert (rgb[others] == NOT_EVALUATED).all()
    labels = e["world/calibrated/lm/tcp"]["static"]["Points3D:labels"]
    assert labels[idx[k]] == f"sample {idx[k]}: {after[k]:+.3f} mm"
    legend = e["runs/lm/legend"]["static"]["TextDocument:text"][0]
    scale = np.max(np.abs(after))
    assert f"−{scale:.3f} mm" in legend and f"+{scale:.3f} mm" in legend


def test_residual_colors_diverging_scale() -> None:
    from sessions.recording_layout import NOT_EVALUATED, RESIDUAL_MID, RESIDUAL_NEG, RESIDUAL_POS, residual_colors

    rgb, scale = residual_colors([0.01, -0.04, 0.0, np.nan, 0.02])
    assert scale == pytest.approx(0.04)
    np.testing.assert_array_equal(rgb[1], RESIDUAL_NEG)  # the largest |residual| gets the extreme colour
    np.testing.assert_array_equal(rgb[2], RESIDUAL_MID)
    np.testing.assert_array_equal(rgb[3], NOT_EVALUATED)
    assert rgb[4, 2] < rgb[0, 2] < RESIDUAL_MID[2] and rgb[4, 0] > rgb[4, 2]  # warmer as it grows
    rgb, scale = residual_colors([0.5, -0.1], scale=0.25)  # beyond a stated scale: clipped to the extreme
    np.testing.assert_array_equal(rgb[0], RESIDUAL_POS)
    rgb, scale = residual_colors([np.nan, 0.0])
    assert scale == 0.0 and (rgb[1] == RESIDUAL_MID).all() and (rgb[0] == NOT_EVALUATED).all()


def test_place_plane_and_caption() -> None:
    from sessions.recording_layout import place_plane, plane_caption

    pts = np.array([[0.0, 0.0, 10.0], [5.0, 1.0, 14.0]])
    placed, fitted = place_plane({"normal": [0.0, 0.0, 2.0]}, pts)
    assert not fitted and placed["offset_mm"] == pytest.approx(12.0) and placed["normal"] == [0.0, 0.0, 1.0]
    placed, fitted = place_plane({"normal": [0.0, 0.0, 2.0], "offset_mm": 100.0}, pts)
    assert fitted and placed["offset_mm"] == pytest.approx(50.0)
    assert plane_caption("P1", False) == "P1 (nominal orientation, not yet fitted)"
    assert plane_caption("P1", True) == "P1" and plane_caption("P1", True, "lm") == "P1 (fitted, run lm)"


def test_blueprint_a_technician_reads() -> None:
    """The 3D cell first, then cost and RMS per block per run; sample series and documents in tabs; plain names
    with units, no entity paths."""
    import rerun.blueprint as rrb

    from sessions.recording_layout import blueprint, cell_contents, view_names

    for runs in ([], ["ampc", "lm"]):
        bp = blueprint(runs)
        assert isinstance(bp, rrb.Blueprint)
        names = view_names(bp)
        assert names[:4] == ["Robot cell 3D (mm)", "Colour scale", "Cost", "RMS per block (mm)"]
        assert {"Cable length L (mm)", "Dial reading D (mm)", "Cable residual per sample (mm)", "Session"} <= set(
            names
        )
        assert not any("/" in n or "_" in n for n in names), names
        assert len(names) == len(set(names))
    assert "lm: DH table" in names and "ampc: report" in names
    tabs = bp.root_container.contents[1].contents[2]
    assert isinstance(tabs, rrb.Tabs) and len(tabs.contents) == 11  # secondary views in tabs
    assert cell_contents(["ampc", "lm"]) == ["+ /world/robot/nominal/**", "+ /world/selection",
                                             "+ /world/calibrated/lm/**"]  # fmt: skip
    assert "+ /world/**" in cell_contents([])
    # after a run the viewer opens on the solver-iteration timeline: the cost and RMS series draw at once
    assert getattr(bp, "time_panel", None) is not None and getattr(blueprint([]), "time_panel", None) is None
