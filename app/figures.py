"""The wizard's figures. They are drawn in ``robocal_plots`` (the one plotting module, also used by the HTML
report and the benchmark); this module names them for the pages and adapts the wizard's own types to
:func:`tcp_figure` (PlaneSpec normals, :func:`app.services.tcp_points`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import plotly.graph_objects as go

from robocal.data import Dataset
from robocal.kinematics import RobotModel
from robocal_plots import (
    PHASE_NAMES,
    accuracy_map_figure,
    convergence_figure,
    convergence_layout,
    correction_figure,
    dh_delta_figure,
    index_curve_figure,
    phase_spans,
    residual_figure,
    update_convergence_figure,
)
from robocal_plots import plane_map_figure as _plane_map_figure
from robocal_plots import tcp_figure as _tcp_figure

from .services import tcp_points
from .state import PlaneSpec

__all__ = ["PHASE_NAMES", "accuracy_map_figure", "convergence_figure", "convergence_layout", "correction_figure",
           "dh_delta_figure", "index_curve_figure", "phase_spans", "plane_map_figure", "residual_figure", "tcp_figure",
           "update_convergence_figure"]


def tcp_figure(ds: Dataset, robot: RobotModel, planes: Sequence[PlaneSpec] = (),
               selected: np.ndarray | None = None, excluded: np.ndarray | None = None,
               height: int = 520) -> go.Figure:
    """Captured TCP points (nominal kinematics of ``robot``) coloured by plane, the planes fitted to the dial
    contact points, excluded samples as grey crosses and selected poses as large rings."""
    tcp, contact = tcp_points(ds, robot)
    normals = {p.label: np.array(p.normal()) for p in planes}
    return _tcp_figure(ds, tcp, contact, normals, selected=selected, excluded=excluded, height=height)


def plane_map_figure(ds: Dataset, robot: RobotModel, planes: Sequence[PlaneSpec] = (),
                     selected: np.ndarray | None = None, height: int = 420) -> go.Figure:
    """Each plane seen face-on: the dial contact points (nominal kinematics of ``robot``) in the plane's own
    coordinates as shaded cells, the selected poses as rings (flat: drawn at once, where the 3D view takes
    seconds)."""
    _, contact = tcp_points(ds, robot)
    normals = {p.label: np.array(p.normal()) for p in planes}
    return _plane_map_figure(ds, contact, normals, selected=selected, height=height)
