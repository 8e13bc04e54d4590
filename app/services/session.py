"""Wizard sessions (create, state, choices) and the robot of a session."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import sessions as store
from robocal.kinematics import PRESETS, RobotModel

from ..state import (
    WizardState,
)

MAX_ROBOT_JSON_BYTES = 1_000_000


class ReadOnlyError(ValueError):
    """The session is archived (read-only)."""


# ------------------------------------------------------------------------------------------------ sessions
def create_wizard_session(state: WizardState, root: str | Path | None = None) -> tuple[store.Session, WizardState]:
    """Create a session folder from the wizard's session step; returns it and its state."""
    if not state.operator.strip():
        raise ValueError("operator: enter the name of the person calibrating")
    robot: RobotModel | dict[str, Any] = state.robot_model()
    if state.robot is not None:  # the dict as chosen: keeps a URDF's limits_deg (the session's exports use them)
        robot = state.robot
    session = store.create_session(
        root, operator=state.operator.strip(), robot=robot, planes=[p.to_dict() for p in state.planes]
    )
    m = store.update_manifest(session, wizard=state.wizard_dict())
    return session, WizardState.from_manifest(m)


def load_state(session: store.Session) -> WizardState:
    return WizardState.from_manifest(store.read_manifest(session))


def save_fields(session: store.Session, **changes: Any) -> WizardState:
    """Change some wizard fields: read-modify-write of the manifest under the session lock (so two tabs that
    change different fields never lose each other's change). Archived sessions raise :class:`ReadOnlyError`."""
    known = set(WizardState.__dataclass_fields__) - {"session_id", "status"}
    bad = sorted(set(changes) - known)
    if bad:
        raise ValueError(f"unknown wizard field(s): {', '.join(bad)}")
    if "planes" in changes:
        changes["planes"] = tuple(changes["planes"])
    for k in ("excluded", "compare"):
        if k in changes:
            changes[k] = tuple(changes[k])

    def fn(m: dict[str, Any]) -> None:
        if m.get("status") == "archived":
            raise ReadOnlyError(f"session {session.id!r} is archived; it is read-only (open it to view only)")
        st = replace(WizardState.from_manifest(m), **changes)
        m.update(st.manifest_fields())

    return WizardState.from_manifest(store.update_manifest(session, fn=fn))


def session_choices(root: str | Path | None = None) -> list[dict[str, Any]]:
    """Sessions for the resume list (newest first)."""
    return sorted(store.list_sessions(root), key=lambda e: str(e.get("created") or e["id"]), reverse=True)


# --------------------------------------------------------------------------------------------------- robot
def robot_from_json_bytes(data: bytes, filename: str) -> dict[str, Any]:
    """Parse and validate an uploaded robot JSON; returns the robot dict (RobotModel.to_dict)."""
    name = Path(filename).name or "robot.json"
    if len(data) > MAX_ROBOT_JSON_BYTES:
        raise ValueError(f"{name}: larger than {MAX_ROBOT_JSON_BYTES // 1000} kB; a robot JSON is a few hundred bytes")
    try:
        obj = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{name}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{name}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    return RobotModel.from_dict(obj, where=name).to_dict()


def robot_from_urdf_bytes(data: bytes, filename: str) -> dict[str, Any]:
    """Parse an uploaded URDF (robocal.urdf_dh: its chain as a DH model, tool and joint limits); returns the robot
    dict (RobotModel.to_dict, with ``limits_deg`` when every joint is limited). One ValueError line per problem."""
    from robocal.urdf_dh import chain_to_dh
    from robocal.urdf_in import MAX_URDF_BYTES, parse_urdf

    name = Path(filename).name or "robot.urdf"
    if len(data) > MAX_URDF_BYTES:
        raise ValueError(f"{name}: larger than {MAX_URDF_BYTES // 1_000_000} MB; a URDF is a few hundred kB")
    u = chain_to_dh(parse_urdf(data, name), name)
    return {**RobotModel(**u.model_fields()).to_dict(), **u.limits_json()}


def robot_from_upload(data: bytes, filename: str) -> dict[str, Any]:
    """An uploaded robot description: a URDF (``.urdf``) or else a robot JSON."""
    if Path(filename).suffix.lower() == ".urdf":
        return robot_from_urdf_bytes(data, filename)
    return robot_from_json_bytes(data, filename)


def preset_robot(name: str) -> dict[str, Any]:
    if name not in PRESETS:
        raise ValueError(f"unknown robot preset {name!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[name].to_dict()
