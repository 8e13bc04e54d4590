"""Denavit–Hartenberg kinematics with Hayati's tilt, batch axis first.

Eq. (1) of the paper: A_i = RotZ(θ_i)·TransZ(d_i)·TransX(a_i)·RotX(α_i), θ_i = q_i + theta_offset_i, extended by
Hayati's (MDH) β: A_i = … ·RotX(α_i)·RotY(β_i). β_i tilts the axis of joint i+1 about link i's y axis; standard DH
has no parameter for that where consecutive axes are (nearly) parallel (α_i ≈ 0), so a real arm's J2/J3 pair needs
it. β is 0 in every preset; with β = 0 the model is standard DH exactly. An optional fixed base transform puts the
DH frame 0 in the robot's base frame: T = Base·A_1…A_6·Tool (a URDF's base link below joint 1).
Units: angles in degrees at every public boundary, lengths in mm.

The 24 DH parameters are packed in the order of eq. (5): α1..α6, a1..a6, d1..d6, θ1..θ6
(names ``alpha1`` … ``theta6``), in degrees and mm; the kinematic vector a calibration estimates appends the six
tilts (``beta1`` … ``beta6``, deg): 30 values in KIN_NAMES order.

(One module over 500 lines on purpose: the model, its JSON schema and the three forms of the forward kinematics —
frames, the Jacobian, the population batch — share the parameter layout and composition order; a change to one
must be made to all, which is easiest where they sit together and are tested together.)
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
from .rotations import rpy_of as rpy_of  # re-exported: the inverse of rpy_matrix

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
# the kinematic parameter vector of a calibration: the DH table, then Hayati's tilts
KIN_NAMES: tuple[str, ...] = DH_NAMES + tuple(f"beta{i + 1}" for i in range(N_JOINTS))
KIN_UNITS: tuple[str, ...] = DH_UNITS + ("deg",) * N_JOINTS
N_KIN = len(KIN_NAMES)
DH_BETA = slice(N_DH, N_KIN)
# a joint pair counts as parallel (β is its missing parameter) when |α| is within this of 0 or 180 deg
PARALLEL_DEG = 5.0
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
    pitch, yaw); the TCP is its origin and the tool axis its z (zero: TCP = flange). ``beta_deg``: Hayati's tilt per
    link (module docstring; zero: standard DH). ``base_xyz_mm`` / ``base_rpy_deg``: the DH frame 0 in the robot's
    base frame (zero: the same frame). ``work_zone``: optional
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
    beta_deg: FloatArray = field(default_factory=lambda: np.zeros(N_JOINTS))
    base_xyz_mm: FloatArray = field(default_factory=lambda: np.zeros(3))
    base_rpy_deg: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for attr in ("alpha_deg", "a_mm", "d_mm", "theta_offset_deg", "home_deg", "beta_deg"):
            object.__setattr__(self, attr, _arr6(getattr(self, attr), attr))
            getattr(self, attr).setflags(write=False)
        for attr in ("tool_xyz_mm", "tool_rpy_deg", "base_xyz_mm", "base_rpy_deg"):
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
    def kin_params(self) -> FloatArray:
        """Packed (30,) kinematic vector in KIN_NAMES order: the DH table, then the tilts β."""
        return np.concatenate([self.alpha_deg, self.a_mm, self.d_mm, self.theta_offset_deg, self.beta_deg])

    @property
    def has_tool(self) -> bool:
        return bool(np.any(self.tool_xyz_mm != 0) or np.any(self.tool_rpy_deg != 0))

    @property
    def has_base(self) -> bool:
        return bool(np.any(self.base_xyz_mm != 0) or np.any(self.base_rpy_deg != 0))

    @property
    def has_tilt(self) -> bool:
        return bool(np.any(self.beta_deg != 0))

    def parallel_links(self) -> tuple[int, ...]:
        """0-based links i (of the first five) whose α is within PARALLEL_DEG of 0 or ±180°: joints i+1 and i+2 are
        (nominally) parallel, where β_i is the tilt standard DH cannot express."""
        a = np.abs(np.mod(self.alpha_deg[:N_JOINTS - 1] + 90.0, 180.0) - 90.0)
        return tuple(int(i) for i in np.flatnonzero(a <= PARALLEL_DEG))

    def base_transform(self) -> FloatArray:
        """The DH frame 0 in the robot's base frame (4, 4)."""
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(self.base_rpy_deg)
        T[:3, 3] = self.base_xyz_mm
        return T

    def tool_transform(self) -> FloatArray:
        """The tool frame in the flange frame (4, 4)."""
        T = np.eye(4)
        T[:3, :3] = rpy_matrix(self.tool_rpy_deg)
        T[:3, 3] = self.tool_xyz_mm
        return T

    def with_params(self, x: FloatArray, name: str | None = None) -> RobotModel:
        """Return a copy with the packed DH vector ``x``: (24,) DH_NAMES (the tilts β kept) or (30,) KIN_NAMES (the
        tilts too); tool, base and work zone kept."""
        x = np.asarray(x, dtype=float)
        if x.shape not in ((N_DH,), (N_KIN,)):
            raise ValueError(f"DH vector: expected {N_DH} or {N_KIN} values, got {x.size}")
        # the fits build a model per evaluation: validate the one new vector, keep this model's checked arrays
        x = x.copy()
        x.setflags(write=False)
        out = object.__new__(RobotModel)
        attrs = ("alpha_deg", "a_mm", "d_mm", "theta_offset_deg") + (("beta_deg",) if x.size == N_KIN else ())
        for j, attr in enumerate(attrs):
            part = x[N_JOINTS * j: N_JOINTS * (j + 1)]
            if not np.all(np.isfinite(part)):
                raise ValueError(f"{attr}: values must be finite")
            object.__setattr__(out, attr, part)
        kept = ("name", name or self.name), ("home_deg", self.home_deg), ("tool_xyz_mm", self.tool_xyz_mm), \
            ("tool_rpy_deg", self.tool_rpy_deg), ("work_zone", self.work_zone), ("base_xyz_mm", self.base_xyz_mm), \
            ("base_rpy_deg", self.base_rpy_deg)
        for attr, value in kept + ((("beta_deg", self.beta_deg),) if x.size == N_DH else ()):
            object.__setattr__(out, attr, value)
        return out

    def to_dict(self) -> dict[str, Any]:
        """Robot JSON: ``{"name", "dh": [{alpha_deg, a_mm, d_mm, theta_offset_deg, beta_deg?} × 6], "home_deg",
        "tool"?, "base"?, "work_zone"?}`` (``beta_deg`` on every joint when any tilt is non-zero)."""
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
        if self.has_tilt:  # only where tilted: a standard DH table stays byte-identical
            for row, b in zip(out["dh"], self.beta_deg, strict=True):
                row["beta_deg"] = float(b)
        if self.has_tool:
            out["tool"] = {"xyz_mm": [float(v) for v in self.tool_xyz_mm],
                           "rpy_deg": [float(v) for v in self.tool_rpy_deg]}
        if self.has_base:
            out["base"] = {"xyz_mm": [float(v) for v in self.base_xyz_mm],
                           "rpy_deg": [float(v) for v in self.base_rpy_deg]}
        if self.work_zone is not None:
            out["work_zone"] = dict(self.work_zone)
        return out

    @staticmethod
    def from_dict(obj: Any, where: str = "robot JSON") -> RobotModel:
        """Parse the robot JSON schema; every malformed field gives one ValueError line naming ``where`` and the field.

        ``dh``: 6 objects with finite ``alpha_deg``, ``theta_offset_deg`` (|v| <= 360 deg), ``a_mm``, ``d_mm``
        (|v| <= 100 000 mm), optional ``beta_deg`` (|v| <= 90 deg, default 0); optional ``home_deg``: 6 finite joint
        angles (|q| <= 720 deg); optional ``name``: a string; optional ``tool`` and ``base`` {xyz_mm, rpy_deg} and
        ``work_zone`` (see the class). Other keys are ignored.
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
        beta: list[float] = []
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
            b = row.get("beta_deg", 0.0)
            if not number(b):
                raise ValueError(f"{where}: dh[{i}].beta_deg must be a finite number, got {shown(b)}")
            if abs(b) > 90.0:
                raise ValueError(f"{where}: dh[{i}].beta_deg = {b!r} is out of range (|beta_deg| <= 90 deg)")
            beta.append(float(b))
        home = obj.get("home_deg", [0.0] * N_JOINTS)
        if not isinstance(home, list) or len(home) != N_JOINTS or not all(number(v) for v in home):
            raise ValueError(f"{where}: 'home_deg' must be a list of {N_JOINTS} finite joint angles (deg), got {shown(home)}")
        if any(abs(v) > 720.0 for v in home):
            raise ValueError(f"{where}: 'home_deg' = {home!r} is out of range (|q| <= 720 deg)")
        name = obj.get("name", "robot")
        if not isinstance(name, str):
            raise ValueError(f"{where}: 'name' must be a string, got {shown(name)}")
        for i in range(N_JOINTS - 1):  # joints i+1 and i+2 on one line: one of them is redundant
            al = abs((cols["alpha_deg"][i] + 90.0) % 180.0 - 90.0)
            if abs(cols["a_mm"][i]) < 1e-9 and al < 1e-9 and abs(beta[i]) < 1e-9:
                raise ValueError(f"{where}: dh[{i}]: joints {i + 1} and {i + 2} turn about the same line (a_mm = 0, "
                                 f"alpha_deg = {cols['alpha_deg'][i]:g}): the model is degenerate, one of the two joints "
                                 "adds nothing; check the table")

        def frame(key: str) -> tuple[FloatArray, FloatArray]:
            xyz, rpy = np.zeros(3), np.zeros(3)
            if key not in obj:
                return xyz, rpy
            f = obj[key]
            if not isinstance(f, dict):
                raise ValueError(f"{where}: '{key}' must be an object with 'xyz_mm' and 'rpy_deg'")
            unknown = set(f) - {"xyz_mm", "rpy_deg"}
            if unknown:
                raise ValueError(f"{where}: '{key}' has unknown keys {', '.join(sorted(unknown))} (valid: xyz_mm, rpy_deg)")
            if "xyz_mm" in f:
                xyz = _finite_vector(f["xyz_mm"], 3, f"{where}: '{key}.xyz_mm'")
            if "rpy_deg" in f:
                rpy = _finite_vector(f["rpy_deg"], 3, f"{where}: '{key}.rpy_deg'")
            return xyz, rpy

        tool_xyz, tool_rpy = frame("tool")
        base_xyz, base_rpy = frame("base")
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
                          beta_deg=np.asarray(beta), base_xyz_mm=base_xyz, base_rpy_deg=base_rpy,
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
    + d c2 — the same numbers as the 4×4 products, without the batched small-matrix multiplies; a tilt β_i then
    turns x_i, z_i about y_i (x ← cβ x − sβ z, z ← sβ x + cβ z). T_0 is the base transform (identity by default).
    """
    q = _check_q(q_deg)
    n = q.shape[0]
    th = (q + model.theta_offset_deg) * DEG
    al = model.alpha_deg * DEG
    ct, st = np.cos(th), np.sin(th)  # (N, 6)
    ca, sa = np.cos(al), np.sin(al)  # (6,)
    be = model.beta_deg * DEG
    cb, sb = np.cos(be), np.sin(be)
    T = np.zeros((n, N_JOINTS + 1, 4, 4))
    T[:, :, 3, 3] = 1.0
    T[:, 0] = model.base_transform()
    for i in range(N_JOINTS):  # loop over joints, not samples
        prev = T[:, i]
        c0, c1, c2, o = prev[:, :3, 0], prev[:, :3, 1], prev[:, :3, 2], prev[:, :3, 3]
        cti, sti = ct[:, i, None], st[:, i, None]
        x = cti * c0 + sti * c1
        w = sti * c0 - cti * c1  # −(y direction before the twist)
        cur = T[:, i + 1]
        z = sa[i] * w + ca[i] * c2
        cur[:, :3, 0] = cb[i] * x - sb[i] * z
        cur[:, :3, 1] = ca[i] * (-w) + sa[i] * c2
        cur[:, :3, 2] = sb[i] * x + cb[i] * z
        cur[:, :3, 3] = o + model.a_mm[i] * x + model.d_mm[i] * c2
    return T


def fk(model: RobotModel, q_deg: Any) -> FloatArray:
    """TCP pose T (N, 4, 4) in the base frame, mm: the flange frame times the tool frame."""
    T = frames(model, q_deg)[:, -1]
    return T @ model.tool_transform() if model.has_tool else T


def fk_jacobian(model: RobotModel, q_deg: Any) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """TCP position p (N,3) mm, tool z axis z (N,3), and their analytic Jacobians w.r.t. the 30 kinematic parameters.

    Returns ``(p, z, Jp, Jz)`` with Jp (N, 3, 30) in mm per unit parameter (mm/deg for angles, mm/mm for
    lengths) and Jz (N, 3, 30) in 1/deg or 1/mm, columns in KIN_NAMES order (the first 24 are DH_NAMES).

    The frames are composed as in :func:`frames`, on contiguous (3, N) component arrays (a calibration evaluates
    this Jacobian dozens of times: the strided (N, 7, 4, 4) layout cost twice the time).
    """
    q = _check_q(q_deg)
    n = q.shape[0]
    th = ((q + model.theta_offset_deg) * DEG).T  # (6, N)
    ct, st = np.cos(th), np.sin(th)
    al = model.alpha_deg * DEG
    ca, sa = np.cos(al), np.sin(al)
    be = model.beta_deg * DEG
    cb, sb = np.cos(be), np.sin(be)
    base = model.base_transform()
    c0, c1, c2 = (np.repeat(base[:3, k:k + 1], n, axis=1) for k in range(3))  # axes of T_0, (3, N)
    o = np.repeat(base[:3, 3:4], n, axis=1)
    z_prev = np.empty((N_JOINTS, 3, n))  # z_{i-1}: axis of θ_i and d_i
    o_prev = np.empty((N_JOINTS, 3, n))
    x_cur = np.empty((N_JOINTS, 3, n))  # x_i before the tilt: axis of a_i and α_i
    y_cur = np.empty((N_JOINTS, 3, n))  # y_i: axis of β_i
    o_cur = np.empty((N_JOINTS, 3, n))
    for i in range(N_JOINTS):  # loop over joints, not samples
        z_prev[i], o_prev[i] = c2, o
        x = ct[i] * c0 + st[i] * c1
        w = st[i] * c0 - ct[i] * c1  # −(y direction before the twist)
        o = o + model.a_mm[i] * x + model.d_mm[i] * c2
        zz = sa[i] * w + ca[i] * c2
        c0, c1, c2 = cb[i] * x - sb[i] * zz, sa[i] * c2 - ca[i] * w, sb[i] * x + cb[i] * zz
        x_cur[i], y_cur[i], o_cur[i] = x, c1, o
    if model.has_tool:  # the tool rides on the flange
        tool = model.tool_transform()
        p = o + c0 * tool[0, 3] + c1 * tool[1, 3] + c2 * tool[2, 3]
        z = c0 * tool[0, 2] + c1 * tool[1, 2] + c2 * tool[2, 2]
    else:
        p, z = o, c2
    Jp = np.empty((N_KIN, 3, n))  # (parameter, xyz, sample): transposed once at the end
    Jz = np.zeros((N_KIN, 3, n))
    # α_i: rotation about x_i through o_i; a_i: translation along x_i
    _cross_rows(Jp[DH_ALPHA], x_cur, p - o_cur)
    _cross_rows(Jz[DH_ALPHA], x_cur, np.broadcast_to(z, x_cur.shape))
    Jp[DH_A] = x_cur
    # d_i: translation along z_{i-1}; θ_i: rotation about z_{i-1} through o_{i-1}
    Jp[DH_D] = z_prev
    _cross_rows(Jp[DH_THETA], z_prev, p - o_prev)
    _cross_rows(Jz[DH_THETA], z_prev, np.broadcast_to(z, z_prev.shape))
    # β_i: rotation about y_i through o_i
    _cross_rows(Jp[DH_BETA], y_cur, p - o_cur)
    _cross_rows(Jz[DH_BETA], y_cur, np.broadcast_to(z, y_cur.shape))
    for blk in (DH_ALPHA, DH_THETA, DH_BETA):
        Jp[blk] *= DEG
        Jz[blk] *= DEG
    # p, z contiguous (the residuals' row sums then do not depend on how many samples there are); the Jacobians
    # (N, 3, 30) views of their (30, 3, N) blocks (CalibrationProblem contracts them in that order)
    return np.ascontiguousarray(p.T), np.ascontiguousarray(z.T), Jp.transpose(2, 1, 0), Jz.transpose(2, 1, 0)


def _cross_rows(out: FloatArray, a: FloatArray, b: FloatArray) -> None:
    """out = a × b over axis 1 for (J, 3, N) arrays (``b`` broadcastable to ``a``)."""
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def perturbed(model: RobotModel, delta: Any, name: str | None = None) -> RobotModel:
    """Model with the packed DH vector shifted by ``delta`` (deg, mm): (24,) in DH_NAMES order, or (30,) in
    KIN_NAMES order (the tilts too)."""
    dx = np.asarray(delta, dtype=float)
    return model.with_params((model.kin_params if dx.size == N_KIN else model.params) + dx, name=name)


def fk_batch(params: Any, q_deg: Any, tool: FloatArray | None = None,
             base: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """TCP position p (M, N, 3) mm and tool z axis z (M, N, 3) for M packed vectors (M, 24) DH or (M, 30) KIN_NAMES
    at q (N, 6) deg; ``tool`` (4, 4) is the tool frame in the flange frame (default identity: TCP = flange),
    ``base`` (4, 4) the DH frame 0 in the robot's base frame (default identity).

    Vectorised over models and samples (population solvers): the tool point and axis are carried from the
    flange back to the base through A_6 … A_1, each applied as RotY(β), RotX(α), Trans(a, d), RotZ(θ) on (M, N)
    arrays.
    """
    X = np.asarray(params, dtype=float)
    if X.ndim != 2 or X.shape[1] not in (N_DH, N_KIN):
        raise ValueError(f"DH vectors: expected shape (M, {N_DH}) or (M, {N_KIN}), got {X.shape}")
    q = _check_q(q_deg) * DEG
    cq, sq = np.cos(q), np.sin(q)  # (N, 6)
    al, a, d, off = X[:, DH_ALPHA] * DEG, X[:, DH_A], X[:, DH_D], X[:, DH_THETA] * DEG
    ca, sa, co, so = np.cos(al), np.sin(al), np.cos(off), np.sin(off)  # (M, 6)
    tilted = X.shape[1] == N_KIN and bool(np.any(X[:, DH_BETA]))
    if tilted:
        be = X[:, DH_BETA] * DEG
        cb, sb = np.cos(be), np.sin(be)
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
        if tilted:  # RotY(β)
            c_b, s_b = cb[:, i, None], sb[:, i, None]
            px, pz = px * c_b + pz * s_b, pz * c_b - px * s_b
            zx, zz = zx * c_b + zz * s_b, zz * c_b - zx * s_b
        # RotX(α)
        py, pz = py * c_a - pz * s_a, py * s_a + pz * c_a
        zy, zz = zy * c_a - zz * s_a, zy * s_a + zz * c_a
        # TransX(a)·TransZ(d) (points only)
        px = px + a[:, i, None]
        pz = pz + d[:, i, None]
        # RotZ(θ)
        px, py = px * ct - py * st, px * st + py * ct
        zx, zy = zx * ct - zy * st, zx * st + zy * ct
    P, Z = np.stack([px, py, pz], axis=-1), np.stack([zx, zy, zz], axis=-1)
    if base is not None:
        P = P @ base[:3, :3].T + base[:3, 3]
        Z = Z @ base[:3, :3].T
    return P, Z


def fk_points(model: RobotModel, q_deg: Any) -> tuple[FloatArray, FloatArray]:
    """TCP position p (N, 3) mm and tool z axis z (N, 3) of one model (tilts, tool and base included), the
    vectorised FK without Jacobians."""
    p, z = fk_batch(model.kin_params[None], q_deg, model.tool_transform() if model.has_tool else None,
                    model.base_transform() if model.has_base else None)
    return p[0], z[0]
