"""Text exports: the calibrated DH table and the joint zero-offset corrections, as CSV with a ``#`` comment header.

Both read back with ``pandas.read_csv(path, comment="#")`` or any CSV reader that skips ``#`` lines.

Joint-offset sign convention (also written into the file): ``correction_deg`` = Δθ_i, the calibrated change of
the DH θ offset of joint i (θ_i = q_i + θoff_i). After re-mastering, the same physical joint position must read
``q_new = q_old + correction_deg``. On a controller that computes q = encoder angle − zero offset this means
``new zero offset = old zero offset − correction_deg``; on one that computes q = encoder angle + zero offset,
``new zero offset = old zero offset + correction_deg``.
"""

from __future__ import annotations

import csv
import io
import math

from ..kinematics import DH_NAMES, DH_UNITS, N_JOINTS
from .gate import FIXED, Gate
from .result import CalibratedKinematics

SIGN_CONVENTION = (
    "Sign convention: correction_deg is the change of the DH theta offset of the joint (theta = q + offset). "
    "After re-mastering, the same physical joint position must read q_new = q_old + correction_deg. A controller "
    "with q = encoder - zero_offset needs new zero_offset = old zero_offset - correction_deg; one with "
    "q = encoder + zero_offset needs new zero_offset = old zero_offset + correction_deg."
)


def _num(v: float) -> str:
    return "" if not math.isfinite(v) else repr(float(v))


def _header(lines: list[str]) -> str:
    return "".join(f"# {ln}\n" for ln in lines)


def provenance(kin: CalibratedKinematics) -> list[str]:
    """Header lines every export starts with."""
    tool = "robot file tool" if kin.tool_given else "none (TCP = flange origin)"
    return [f"robocal calibration of {kin.robot} from {kin.source}; kinematics: {kin.kinematics}; tool: {tool}"]


def dh_csv(kin: CalibratedKinematics, g: Gate, notes: tuple[str, ...] = ()) -> str:
    """One row per DH parameter: nominal, calibrated, delta, 1σ, status, exported value and exported delta;
    ``notes``: more header lines."""
    buf = io.StringIO()
    buf.write(_header([*provenance(kin), g.describe(), *notes,
                       "Columns: exported is the value to use (nominal + exported_delta); std is 1 sigma (empty: "
                       "not estimated); status says why a parameter is exported at nominal."]))
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["parameter", "joint", "unit", "nominal", "calibrated", "delta", "std", "status", "exported",
                "exported_delta", "note"])
    nom, cal = kin.nominal.params, kin.calibrated.params
    for k, name in enumerate(DH_NAMES):
        note = kin.fixed.get(name, "") if g.status[k] == FIXED else ""
        if g.adjusted and g.status[k] != FIXED and g.exported_delta[k] not in (0.0, g.delta[k]):
            note = "re-adjusted for the parameters reset to nominal"
        w.writerow([name, k % N_JOINTS + 1, DH_UNITS[k], repr(float(nom[k])), repr(float(cal[k])),
                    repr(float(g.delta[k])), _num(g.sigma[k]), g.status[k],
                    repr(float(nom[k] + g.exported_delta[k])), repr(float(g.exported_delta[k])), note])
    return buf.getvalue()


def joint_offsets_csv(kin: CalibratedKinematics, g: Gate, notes: tuple[str, ...] = ()) -> str:
    """Per joint: the zero-offset correction (deg; the calibrated Δθ unless gated), the calibrated Δθ, its 1σ and
    status; ``notes``: more header lines."""
    buf = io.StringIO()
    theta = [6 * 3 + i for i in range(N_JOINTS)]
    other = [n for k, n in enumerate(DH_NAMES) if not n.startswith("theta") and g.significant[k]
             and g.exported_delta[k] != 0.0]
    lines = [*provenance(kin), SIGN_CONVENTION, g.describe(), *notes]
    if other:
        kind = "significant" if g.n_sigma > 0 else "changed by the calibration"
        lines.append(f"Joint offsets carry only the theta changes. Also {kind}, and not representable as joint "
                     f"offsets: {', '.join(other)}; use the URDF export or robocal compensate for the full correction.")
    buf.write(_header(lines))
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["joint", "correction_deg", "calibrated_delta_deg", "std_deg", "status"])
    for i, k in enumerate(theta):
        w.writerow([i + 1, repr(float(g.exported_delta[k])), repr(float(g.delta[k])), _num(g.sigma[k]), g.status[k]])
    return buf.getvalue()
