"""Standard Denavit–Hartenberg kinematics, batch axis first.

Eq. (1) of the paper: A_i = RotZ(θ_i)·TransZ(d_i)·TransX(a_i)·RotX(α_i), θ_i = q_i + theta_offset_i.
Units: angles in degrees at every public boundary, lengths in mm.

The 24 DH parameters are packed in the order of eq. (5): α1..α6, a1..a6, d1..d6, θ1..θ6
(names ``alpha1`` … ``theta6``), in degrees and mm.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .fileio import atomic_write_text, parse_json, read_input
from .robots import DEFAULT_ROBOT as DEFAULT_ROBOT  # re-exported: defined where importing it loads no numpy

FloatArray = NDArray[np.float64]

N_JOINTS = 6
N_DH = 4 * N_JOINTS  # length of the packed DH vector (α, a, d, θ per joint)
DH_KINDS = ("alpha", "a", "d", "theta")
# the packed vector's blocks, one per DH kind, in DH_KINDS order
DH_ALPHA, DH_A, DH_D, DH_THETA = (slice(k * N_JOINTS, (k + 1) * N_JOINTS) for k in range(len(DH_KINDS)))
DH_NAMES: tuple[str, ...] = tuple(f"{k}{i + 1}" for k in DH_KINDS for i in range(N_JOINTS))
DH_UNITS: tuple[str, ...] = tuple(
    ("deg" if k in ("alpha", "theta") else "mm") for k in DH_KINDS for _ in range(N_JOINTS)
)
DEG = np.pi / 180.0


def _arr6(values: Any, what: str) -> FloatArray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (N_JOINTS,):
        raise ValueError(f"{what}: expected {N_JOINTS} values, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: values must be finite")
    return arr


def _finite_vector(value: Any, n: int, where: str) -> FloatArray:
    """A list of ``n`` finite numbers from JSON, or a ValueError naming ``where``."""
    if not isinstance(value, list) or len(value) != n:
        raise ValueError(f"{where} must be a list of {n} numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise ValueError(f"{where} must be a list of {n} finite numbers, got {v!r}")
    return np.asarray(value, dtype=float)


def rpy_matrix(rpy_deg: FloatArray) -> FloatArray:
    """Rotation (3, 3) of fixed-axis roll, pitch, yaw (deg): Rz(yaw)·Ry(pitch)·Rx(roll)."""
    r, p, y = np.asarray(rpy_deg, dtype=float) * DEG
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


@dataclass(frozen=True)
class RobotModel:
    """A 6-joint arm in standard DH form (degrees, mm).

    ``tool_xyz_mm`` / ``tool_rpy_deg``: the tool (TCP) frame in the flange frame (translation, fixed-axis roll,
    pitch, yaw); the TCP is its origin and the tool axis its z (zero: TCP = flange). ``work_zone``: optional
    description of where this robot is calibrated (``seed_q_deg``, ``centre_mm``, ``anchor_mm``, ``patch_mm``,
    ``spacing_mm``), used by the simulated rig; without it the zone is derived from the kinematics.
    """

    name: str
    alpha_deg: FloatArray
    a_mm: FloatArray
    d_mm: FloatArray
    theta_offset_deg: FloatArray
    home_deg: FloatArray = field(default_factory=lambda: np.zeros(N_JOINTS))
    tool_xyz_mm: FloatArray = field(default_factory=lambda: np.zeros(3))
    tool_rpy_deg: FloatArray = field(default_factory=lambda: np.zeros(3))
    work_zone: dict[str, Any] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        for attr in ("alpha_deg", "a_mm", "d_mm", "theta_offset_deg", "home_deg"):
            object.__setattr__(self, attr, _arr6(getattr(self, attr), attr))
            getattr(self, attr).setflags(write=False)
        for attr in ("tool_xyz_mm", "tool_rpy_deg"):
            arr = np.asarray(getattr(self, attr), dtype=float).reshape(-1)
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"{attr}: expected 3 finite values, got {getattr(self, attr)!r}")
            arr.setflags(write=False)
            object.__setattr__(self, attr, arr)

    @property
    def params(self) -> FloatArray:
        """Packed (24,) vector in DH_NAMES order."""
        return np.concatenate([self.alpha_deg, self.a_mm, self.d_mm, self.theta_offset_deg])

    @property
    def has_tool(self) -> bool:
        return bool(np.any(self.tool_xyz_mm != 0) or np.any(self.tool_rpy_deg != 0))

    def tool_transform(self) -> FloatArray:
        """The tool frame in the flange frame (4, 4)."""
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(self.tool_rpy_deg)
        T[:3, 3] = self.tool_xyz_mm
        return T

    def with_params(self, x: FloatArray, name: str | None = None) -> RobotModel:
        """Return a copy with the packed (24,) DH vector ``x`` (tool and work zone kept)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (N_DH,):
            raise ValueError(f"DH vector: expected {N_DH} values, got {x.size}")
        # the fits build a model per evaluation: validate the one new vector, keep this model's checked arrays
        x = x.copy()
        x.setflags(write=False)
        out = object.__new__(RobotModel)
        for j, attr in enumerate(("alpha_deg", "a_mm", "d_mm", "theta_offset_deg")):
            part = x[N_JOINTS * j: N_JOINTS * (j + 1)]
            if not np.all(np.isfinite(part)):
                raise ValueError(f"{attr}: values must be finite")
            object.__setattr__(out, attr, part)
        for attr, value in (("name", name or self.name), ("home_deg", self.home_deg), ("tool_xyz_mm", self.tool_xyz_mm),
                            ("tool_rpy_deg", self.tool_rpy_deg), ("work_zone", self.work_zone)):
            object.__setattr__(out, attr, value)
        return out

    def to_dict(self) -> dict[str, Any]:
        """Robot JSON: ``{"name", "dh": [{alpha_deg, a_mm, d_mm, theta_offset_deg} × 6], "home_deg", "tool"?,
        "work_zone"?}``."""
        out: dict[str, Any] = {
            "name": self.name,
            "dh": [
                {
                    "alpha_deg": float(self.alpha_deg[i]),
                    "a_mm": float(self.a_mm[i]),
                    "d_mm": float(self.d_mm[i]),
                    "theta_offset_deg": float(self.theta_offset_deg[i]),
                }
                for i in range(N_JOINTS)
            ],
            "home_deg": [float(v) for v in self.home_deg],
        }
        if self.has_tool:
            out["tool"] = {"xyz_mm": [float(v) for v in self.tool_xyz_mm],
                           "rpy_deg": [float(v) for v in self.tool_rpy_deg]}
        if self.work_zone is not None:
            out["work_zone"] = dict(self.work_zone)
        return out

    @staticmethod
    def from_dict(obj: Any, where: str = "robot JSON") -> RobotModel:
        """Parse the robot JSON schema; every malformed field gives one ValueError line naming ``where`` and the field.

        ``dh``: 6 objects with finite ``alpha_deg``, ``theta_offset_deg`` (|v| <= 360 deg), ``a_mm``, ``d_mm``
        (|v| <= 100 000 mm); optional ``home_deg``: 6 finite joint angles (|q| <= 720 deg); optional ``name``:
        a string; optional ``tool`` {xyz_mm, rpy_deg} and ``work_zone`` (see the class). Other keys are ignored.
        """

        def shown(v: Any) -> str:
            if v is None:
                return "null"
            if isinstance(v, bool):
                return "true" if v else "false"
            if isinstance(v, dict):
                return "an object"
            if isinstance(v, list):
                return f"a list of {len(v)}"
            if isinstance(v, str):
                return repr(v[:40])
            return repr(v)

        def number(v: Any) -> bool:
            return not isinstance(v, bool) and isinstance(v, (int, float)) and bool(np.isfinite(v))

        if not isinstance(obj, dict):
            raise ValueError(f"{where}: expected an object with 'name' and 'dh', got {shown(obj)}")
        if "dh" not in obj:
            raise ValueError(f"{where}: missing key 'dh'")
        dh = obj["dh"]
        if not isinstance(dh, list) or len(dh) != N_JOINTS:
            raise ValueError(f"{where}: 'dh' must be a list of {N_JOINTS} joints, got {shown(dh)}")
        limits = {"alpha_deg": (360.0, "deg"), "a_mm": (1e5, "mm"), "d_mm": (1e5, "mm"), "theta_offset_deg": (360.0, "deg")}
        cols: dict[str, list[float]] = {k: [] for k in limits}
        for i, row in enumerate(dh):
            if not isinstance(row, dict):
                raise ValueError(f"{where}: dh[{i}] must be an object, got {shown(row)}")
            for key, (lim, unit) in limits.items():
                if key not in row:
                    raise ValueError(f"{where}: dh[{i}] missing key '{key}'")
                val = row[key]
                if not number(val):
                    raise ValueError(f"{where}: dh[{i}].{key} must be a finite number, got {shown(val)}")
                if abs(val) > lim:
                    raise ValueError(f"{where}: dh[{i}].{key} = {val!r} is out of range (|{key}| <= {lim:g} {unit})")
                cols[key].append(float(val))
        home = obj.get("home_deg", [0.0] * N_JOINTS)
        if not isinstance(home, list) or len(home) != N_JOINTS or not all(number(v) for v in home):
            raise ValueError(f"{where}: 'home_deg' must be a list of {N_JOINTS} finite joint angles (deg), got {shown(home)}")
        if any(abs(v) > 720.0 for v in home):
            raise ValueError(f"{where}: 'home_deg' = {home!r} is out of range (|q| <= 720 deg)")
        name = obj.get("name", "robot")
        if not isinstance(name, str):
            raise ValueError(f"{where}: 'name' must be a string, got {shown(name)}")
        tool_xyz, tool_rpy = np.zeros(3), np.zeros(3)
        if "tool" in obj:
            tool = obj["tool"]
            if not isinstance(tool, dict):
                raise ValueError(f"{where}: 'tool' must be an object with 'xyz_mm' and 'rpy_deg'")
            unknown = set(tool) - {"xyz_mm", "rpy_deg"}
            if unknown:
                raise ValueError(f"{where}: 'tool' has unknown keys {', '.join(sorted(unknown))} (valid: xyz_mm, rpy_deg)")
            if "xyz_mm" in tool:
                tool_xyz = _finite_vector(tool["xyz_mm"], 3, f"{where}: 'tool.xyz_mm'")
            if "rpy_deg" in tool:
                tool_rpy = _finite_vector(tool["rpy_deg"], 3, f"{where}: 'tool.rpy_deg'")
        zone = obj.get("work_zone")
        if zone is not None:
            if not isinstance(zone, dict):
                raise ValueError(f"{where}: 'work_zone' must be an object")
            sizes = {"seed_q_deg": 6, "centre_mm": 3, "anchor_mm": 3}
            for key, val in zone.items():
                if key in sizes:
                    _finite_vector(val, sizes[key], f"{where}: 'work_zone.{key}'")
                elif key in ("patch_mm", "spacing_mm"):
                    if isinstance(val, bool) or not isinstance(val, (int, float)) or not (np.isfinite(val) and val > 0):
                        raise ValueError(f"{where}: 'work_zone.{key}' must be a positive number, got {val!r}")
                else:
                    raise ValueError(f"{where}: 'work_zone' has unknown key {key!r} (valid: seed_q_deg, centre_mm, "
                                     "anchor_mm, patch_mm, spacing_mm)")
            if "seed_q_deg" not in zone or "centre_mm" not in zone:
                raise ValueError(f"{where}: 'work_zone' needs 'seed_q_deg' and 'centre_mm'")
        return RobotModel(name=name, home_deg=np.asarray(home, dtype=float), tool_xyz_mm=tool_xyz, tool_rpy_deg=tool_rpy, work_zone=zone,
                          **{k: np.asarray(v) for k, v in cols.items()})


def load_robot(path: str | Path) -> RobotModel:
    """Load a robot JSON file (UTF-8, at most 1 MB); every problem is one ValueError line naming the file."""
    p = Path(path)
    data = read_input(p, "robot JSON file", max_bytes=1_000_000, size_hint="; a robot JSON is a few kB")
    obj = parse_json(data, str(p), hint="; save the robot JSON as UTF-8")
    return RobotModel.from_dict(obj, where=str(p))


def save_robot(model: RobotModel, path: str | Path) -> None:
    """Save a robot JSON file."""
    atomic_write_text(path, json.dumps(model.to_dict(), indent=2) + "\n")


ROBOTS_DIR = Path(__file__).resolve().parent / "robots"


def _load_presets() -> dict[str, RobotModel]:
    """The robot presets: one JSON file each in robocal/robots/ (the file name is the preset's name)."""
    out = {}
    for f in sorted(ROBOTS_DIR.glob("*.json")):
        model = load_robot(f)
        out[model.name] = model
    return out


PRESETS: dict[str, RobotModel] = _load_presets()


def get_robot(spec: str | RobotModel) -> RobotModel:
    """A preset name (case-insensitive), a path to a robot JSON file or to a URDF (``.urdf``)."""
    if isinstance(spec, RobotModel):
        return spec
    for key, model in PRESETS.items():
        if key.lower() == str(spec).lower():
            return model
    p = Path(spec)
    if p.suffix.lower() in (".urdf", ".xacro"):  # a URDF's chain as its DH model (robocal.urdf_dh)
        from .urdf_dh import load_urdf

        return RobotModel(**load_urdf(p).model_fields())
    if p.suffix.lower() == ".json" or p.exists():
        if not p.exists():
            raise ValueError(f"robot file not found: {p}")
        return load_robot(p)
    raise ValueError(f"unknown robot preset {spec!r}; choose one of {', '.join(PRESETS)} or a robot JSON or URDF file")


def _check_q(q_deg: Any) -> FloatArray:
    q = np.asarray(q_deg, dtype=float)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != N_JOINTS:
        raise ValueError(f"joint angles: expected shape (N, 6), got {q.shape}")
    return q


def frames(model: RobotModel, q_deg: Any) -> FloatArray:
    """Cumulative frames T_0..T_6 (N, 7, 4, 4) for joint angles q_deg (N, 6) in degrees; T_0 = I.

    T_i = T_{i-1}·A_i with A_i of eq. (1), composed column by column: with c0, c1, c2 the axes of T_{i-1},
    x_i = cθ c0 + sθ c1, y_i = cα(−sθ c0 + cθ c1) + sα c2, z_i = sα(sθ c0 − cθ c1) + cα c2, o_i = o_{i-1} + a x_i
    + d c2 — the same numbers as the 4×4 products, without the batched small-matrix multiplies.
    """
    q = _check_q(q_deg)
    n = q.shape[0]
    th = (q + model.theta_offset_deg) * DEG
    al = model.alpha_deg * DEG
    ct, st = np.cos(th), np.sin(th)  # (N, 6)
    ca, sa = np.cos(al), np.sin(al)  # (6,)
    T = np.zeros((n, N_JOINTS + 1, 4, 4))
    T[:, :, 3, 3] = 1.0
    T[:, 0, :3, :3] = np.eye(3)
    for i in range(N_JOINTS):  # loop over joints, not samples
        prev = T[:, i]
        c0, c1, c2, o = prev[:, :3, 0], prev[:, :3, 1], prev[:, :3, 2], prev[:, :3, 3]
        cti, sti = ct[:, i, None], st[:, i, None]
        x = cti * c0 + sti * c1
        w = sti * c0 - cti * c1  # −(y direction before the twist)
        cur = T[:, i + 1]
        cur[:, :3, 0] = x
        cur[:, :3, 1] = ca[i] * (-w) + sa[i] * c2
        cur[:, :3, 2] = sa[i] * w + ca[i] * c2
        cur[:, :3, 3] = o + model.a_mm[i] * x + model.d_mm[i] * c2
    return T


def fk(model: RobotModel, q_deg: Any) -> FloatArray:
    """TCP pose T (N, 4, 4) in the base frame, mm: the flange frame times the tool frame."""
    T = frames(model, q_deg)[:, -1]
    return T @ model.tool_transform() if model.has_tool else T


def fk_jacobian(model: RobotModel, q_deg: Any) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """TCP position p (N,3) mm, tool z axis z (N,3), and their analytic Jacobians w.r.t. the 24 DH parameters.

    Returns ``(p, z, Jp, Jz)`` with Jp (N, 3, 24) in mm per unit parameter (mm/deg for angles, mm/mm for
    lengths) and Jz (N, 3, 24) in 1/deg or 1/mm, columns in DH_NAMES order.

    The frames are composed as in :func:`frames`, on contiguous (3, N) component arrays (a calibration evaluates
    this Jacobian dozens of times: the strided (N, 7, 4, 4) layout cost twice the time).
    """
    q = _check_q(q_deg)
    n = q.shape[0]
    th = ((q + model.theta_offset_deg) * DEG).T  # (6, N)
    ct, st = np.cos(th), np.sin(th)
    al = model.alpha_deg * DEG
    ca, sa = np.cos(al), np.sin(al)
    c0, c1, c2 = (np.repeat(np.eye(3)[:, k:k + 1], n, axis=1) for k in range(3))  # axes of T_0, (3, N)
    o = np.zeros((3, n))
    z_prev = np.empty((N_JOINTS, 3, n))  # z_{i-1}: axis of θ_i and d_i
    o_prev = np.empty((N_JOINTS, 3, n))
    x_cur = np.empty((N_JOINTS, 3, n))  # x_i: axis of a_i and α_i
    o_cur = np.empty((N_JOINTS, 3, n))
    for i in range(N_JOINTS):  # loop over joints, not samples
        z_prev[i], o_prev[i] = c2, o
        x = ct[i] * c0 + st[i] * c1
        w = st[i] * c0 - ct[i] * c1  # −(y direction before the twist)
        o = o + model.a_mm[i] * x + model.d_mm[i] * c2
        c0, c1, c2 = x, sa[i] * c2 - ca[i] * w, sa[i] * w + ca[i] * c2
        x_cur[i], o_cur[i] = x, o
    if model.has_tool:  # the tool rides on the flange
        tool = model.tool_transform()
        p = o + c0 * tool[0, 3] + c1 * tool[1, 3] + c2 * tool[2, 3]
        z = c0 * tool[0, 2] + c1 * tool[1, 2] + c2 * tool[2, 2]
    else:
        p, z = o, c2
    Jp = np.empty((N_DH, 3, n))  # (parameter, xyz, sample): transposed once at the end
    Jz = np.zeros((N_DH, 3, n))
    # α_i: rotation about x_i through o_i; a_i: translation along x_i
    _cross_rows(Jp[DH_ALPHA], x_cur, p - o_cur)
    _cross_rows(Jz[DH_ALPHA], x_cur, np.broadcast_to(z, x_cur.shape))
    Jp[DH_ALPHA] *= DEG
    Jz[DH_ALPHA] *= DEG
    Jp[DH_A] = x_cur
    # d_i: translation along z_{i-1}; θ_i: rotation about z_{i-1} through o_{i-1}
    Jp[DH_D] = z_prev
    _cross_rows(Jp[DH_THETA], z_prev, p - o_prev)
    _cross_rows(Jz[DH_THETA], z_prev, np.broadcast_to(z, z_prev.shape))
    Jp[DH_THETA] *= DEG
    Jz[DH_THETA] *= DEG
    # p, z contiguous (the residuals' row sums then do not depend on how many samples there are); the Jacobians
    # (N, 3, 24) views of their (24, 3, N) blocks (CalibrationProblem contracts them in that order)
    return np.ascontiguousarray(p.T), np.ascontiguousarray(z.T), Jp.transpose(2, 1, 0), Jz.transpose(2, 1, 0)


def _cross_rows(out: FloatArray, a: FloatArray, b: FloatArray) -> None:
    """out = a × b over axis 1 for (J, 3, N) arrays (``b`` broadcastable to ``a``)."""
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def perturbed(model: RobotModel, delta: Any, name: str | None = None) -> RobotModel:
    """Model with the packed (24,) DH vector shifted by ``delta`` (deg, mm)."""
    return model.with_params(model.params + np.asarray(delta, dtype=float), name=name)


def fk_batch(params: Any, q_deg: Any, tool: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """TCP position p (M, N, 3) mm and tool z axis z (M, N, 3) for M packed DH vectors (M, 24) at q (N, 6) deg;
    ``tool`` (4, 4) is the tool frame in the flange frame (default identity: TCP = flange).

    Vectorised over models and samples (population solvers): the tool point and axis are carried from the
    flange back to the base through A_6 … A_1, each applied as RotX(α), Trans(a, d), RotZ(θ) on (M, N) arrays.
    """
    X = np.asarray(params, dtype=float)
    if X.ndim != 2 or X.shape[1] != N_DH:
        raise ValueError(f"DH vectors: expected shape (M, {N_DH}), got {X.shape}")
    q = _check_q(q_deg) * DEG
    cq, sq = np.cos(q), np.sin(q)  # (N, 6)
    al, a, d, off = X[:, DH_ALPHA] * DEG, X[:, DH_A], X[:, DH_D], X[:, DH_THETA] * DEG
    ca, sa, co, so = np.cos(al), np.sin(al), np.cos(off), np.sin(off)  # (M, 6)
    m, n = X.shape[0], q.shape[0]
    # TCP point (px, py, pz, w=1) and tool axis (zx, zy, zz, w=0) in the flange frame
    if tool is None:
        tool = np.eye(4)
    px, py, pz = (np.full((m, n), float(tool[k, 3])) for k in range(3))
    zx, zy, zz = (np.full((m, n), float(tool[k, 2])) for k in range(3))
    for i in range(N_JOINTS - 1, -1, -1):  # loop over joints, not samples
        c_a, s_a = ca[:, i, None], sa[:, i, None]
        ct = cq[None, :, i] * co[:, i, None] - sq[None, :, i] * so[:, i, None]  # cos(q + offset), (M, N)
        st = sq[None, :, i] * co[:, i, None] + cq[None, :, i] * so[:, i, None]
        # RotX(α)
        py, pz = py * c_a - pz * s_a, py * s_a + pz * c_a
        zy, zz = zy * c_a - zz * s_a, zy * s_a + zz * c_a
        # TransX(a)·TransZ(d) (points only)
        px = px + a[:, i, None]
        pz = pz + d[:, i, None]
        # RotZ(θ)
        px, py = px * ct - py * st, px * st + py * ct
        zx, zy = zx * ct - zy * st, zx * st + zy * ct
    return np.stack([px, py, pz], axis=-1), np.stack([zx, zy, zz], axis=-1)
