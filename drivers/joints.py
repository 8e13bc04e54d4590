"""Joint sources without a controller link: manual entry and a CSV of poses exported from the pendant.

Pose files (``POSES.csv``, also accepted as a pendant export) have the columns ``q1..q6, plane, pose_id``
(degrees; ``plane`` and ``pose_id`` optional for a pendant export: ids default to ``row<N>``).
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from robocal.fileio import read_input

from .base import DeviceError, Reading, check_q

POSE_COLUMNS = ("q1", "q2", "q3", "q4", "q5", "q6", "plane", "pose_id")
_Q_ALIASES = {f"q{i}": (f"q{i}", f"j{i}", f"a{i}", f"q{i}_deg", f"j{i}_deg") for i in range(1, 7)}


@dataclass(frozen=True)
class Pose:
    """A planned or taught joint configuration (degrees) meant to touch ``plane``."""

    pose_id: str
    plane: str
    q_deg: tuple[float, ...]


def read_poses(path: str | Path, require_plane: bool = True) -> list[Pose]:
    """Read a pose CSV; exact messages name the file, row (1-based data row) and column."""
    p = Path(path)
    data = read_input(p, "pose file")  # InputFileError is a ValueError naming the file
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        return _parse_poses(p, text, require_plane)
    except csv.Error as exc:
        raise ValueError(f"{p}: not a valid CSV file ({exc})") from None


def _parse_poses(p: Path, text: str, require_plane: bool) -> list[Pose]:
    with io.StringIO(text, newline="") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip().lower() for h in (reader.fieldnames or [])]
        cols: dict[str, str] = {}
        for qname, aliases in _Q_ALIASES.items():
            found = [h for h in header if h in aliases]
            if not found:
                raise ValueError(f"{p}: missing column '{qname}' (header: {', '.join(header) or 'empty'})")
            cols[qname] = found[0]
        if require_plane and "plane" not in header:
            raise ValueError(f"{p}: missing column 'plane'")
        poses: list[Pose] = []
        seen: dict[str, int] = {}
        for i, raw in enumerate(reader, start=1):
            row = {(k or "").strip().lower(): (v or "").strip() for k, v in raw.items()}
            if not any(row.values()):
                continue
            q: list[float] = []
            for name in _Q_ALIASES:
                text = row.get(cols[name], "")
                try:
                    q.append(float(text))
                except ValueError:
                    raise ValueError(f"{p}: row {i}: column '{name}' is not a number: {text!r}") from None
            qt = check_q(q, f"{p}: row {i}")
            plane = row.get("plane", "")
            if require_plane and not plane:
                raise ValueError(f"{p}: row {i}: empty plane")
            pid = row.get("pose_id", "") or f"row{i}"
            if pid in seen:
                raise ValueError(f"{p}: row {i}: duplicate pose_id {pid!r} (first at row {seen[pid]})")
            seen[pid] = i
            poses.append(Pose(pid, plane, qt))
    return poses


def write_poses(path: str | Path, poses: Sequence[Pose]) -> None:
    """Write a pose CSV (columns q1..q6, plane, pose_id), atomically."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(POSE_COLUMNS)
        for pose in poses:
            w.writerow([f"{v:.6f}" for v in pose.q_deg] + [pose.plane, pose.pose_id])
    tmp.replace(p)


class ManualJointSource:
    """Joint values typed by the operator (wizard or stdin prompt): ``set(q)`` then ``read()``."""

    can_move = False

    def __init__(self, name: str = "joints", q_deg: Sequence[float] | None = None) -> None:
        self.name = name
        self._q: tuple[float, ...] | None = None
        self._t = 0.0
        if q_deg is not None:
            self.set(q_deg)

    def set(self, q_deg: Sequence[float]) -> None:
        """Enter the six joint angles (degrees) shown on the pendant."""
        self._q = check_q(q_deg, f"{self.name}: entered values")
        self._t = time.time()

    def read(self) -> Reading:
        if self._q is None:
            raise DeviceError(f"{self.name}: no joint values entered yet")
        return Reading(value=self._q, timestamp=self._t, raw=("manual " + " ".join(map(repr, self._q))).encode())

    def move_to(self, q_deg: Sequence[float]) -> None:
        raise DeviceError(f"{self.name}: manual joint entry cannot move the robot")

    def close(self) -> None:
        pass


class CsvJointSource:
    """Joint values from a pendant export: ``select(pose_id)`` picks the row the robot is at."""

    can_move = False

    def __init__(self, path: str | Path, name: str = "joints") -> None:
        self.name = name
        self.path = Path(path)
        self.poses = {p.pose_id: p for p in read_poses(self.path, require_plane=False)}
        self._current: Pose | None = None

    def select(self, pose_id: str) -> None:
        if pose_id not in self.poses:
            raise DeviceError(f"{self.name}: pose {pose_id!r} not in {self.path}")
        self._current = self.poses[pose_id]

    def read(self) -> Reading:
        if self._current is None:
            raise DeviceError(f"{self.name}: no pose selected from {self.path}")
        q = self._current.q_deg
        return Reading(value=q, timestamp=time.time(), raw=f"{self.path.name}:{self._current.pose_id}".encode())

    def move_to(self, q_deg: Sequence[float]) -> None:
        raise DeviceError(f"{self.name}: a pendant CSV cannot move the robot")

    def close(self) -> None:
        pass
