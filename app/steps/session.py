"""Step 1 · Session: new or resume; operator; robot preset or uploaded robot JSON or URDF."""

from __future__ import annotations

import streamlit as st

from app import services, ui
from app.state import STEP_TITLES, WizardState, first_open_step
from robocal.kinematics import DEFAULT_ROBOT, PRESETS

c = ui.ctx()
ui.page_header("session")


ROBOT_JSON_HELP = ("A JSON file {\"name\": …, \"dh\": [6 × {\"alpha_deg\", \"a_mm\", \"d_mm\", "
                   "\"theta_offset_deg\"}]} with the robot's nominal standard Denavit–Hartenberg parameters "
                   "(optional: \"tool\", \"limits_deg\"); or the robot's URDF (.urdf: the chain of its 6 revolute "
                   "joints from the root link, read as DH with the base and tool frames and the joint limits).")


def robot_choice(prefix: str) -> tuple[str, object, object]:
    kind = st.radio("Robot", ["Preset", "Robot JSON file"], key=f"{prefix}.robot_kind", horizontal=True,
                    format_func=lambda k: {"Preset": "a known robot", "Robot JSON file": "my robot's file"}[k])
    a, b = st.columns(2)
    preset = a.selectbox("Known robot (nominal kinematics)", list(PRESETS), key=f"{prefix}.preset",
                         index=list(PRESETS).index(DEFAULT_ROBOT) if DEFAULT_ROBOT in PRESETS else 0)
    up = b.file_uploader("Robot description (JSON or URDF), used with 'my robot's file'", type=["json", "urdf"],
                         key=f"{prefix}.robot_json", help=ROBOT_JSON_HELP)
    return kind, preset, up


def robot_from(kind: str, preset: object, up: object) -> tuple[dict, str]:
    if kind == "Preset":
        return services.preset_robot(str(preset)), f"preset:{preset}"
    if up is None:
        raise ValueError("robot: choose a robot JSON file, or pick a preset")
    return services.robot_from_upload(up.getvalue(), up.name), f"upload:{services.safe_filename(up.name)}"  # type: ignore[attr-defined]


if c.session is not None:
    s = c.state
    robot = s.robot_model()
    st.success(f"Session **{c.session.id}** is open — operator {s.operator or '—'}, robot {robot.name}, "
               f"status *{s.status}*.", icon=":material/folder_open:")
    target = first_open_step(c.status)
    cols = st.columns([2, 2, 3])
    with cols[0]:
        st.page_link(ui.page_for(target), label=f"{'Next' if target == 'planes' else 'Continue'}: {STEP_TITLES[target]}",
                     icon=":material/arrow_forward:", query_params={"session": c.session.id})
    with cols[1]:
        if st.button("Close session", key="session.close", icon=":material/close:"):
            ui.open_session(None)
            st.rerun()
    with st.expander("Robot (nominal DH)"):
        table = {"joint": list(range(1, 7)), "alpha (deg)": robot.alpha_deg.tolist(), "a (mm)": robot.a_mm.tolist(),
                 "d (mm)": robot.d_mm.tolist(), "theta offset (deg)": robot.theta_offset_deg.tolist()}
        if robot.has_tilt:  # a URDF whose consecutive axes are nearly, not exactly, parallel
            table["tilt beta (deg)"] = robot.beta_deg.tolist()
        st.dataframe(table, hide_index=True, width="stretch")
        if robot.has_base:
            st.caption("DH frame 0 in the robot's base frame: xyz "
                       f"{', '.join(f'{v:.3f}' for v in robot.base_xyz_mm)} mm, rpy "
                       f"{', '.join(f'{v:.3f}' for v in robot.base_rpy_deg)}°")
        if c.progress.n_runs == 0 and not c.readonly:
            with st.form("change_robot"):
                kind, preset, up = robot_choice("edit")
                if st.form_submit_button("Change robot"):
                    try:
                        rd, src = robot_from(kind, preset, up)
                        services.save_fields(c.session, robot=rd, robot_source=src)
                        st.rerun()
                    except ValueError as exc:
                        st.error(str(exc))
        else:
            st.caption("The robot cannot be changed once a calibration has been run (start a new session).")

others = st.expander("Start another session, or resume one") if c.session is not None else st.container()
with others:
    tab_new, tab_resume = st.tabs(["New session", "Resume a session"])
with tab_new:
    with st.form("new_session"):
        operator = st.text_input("Operator", key="new.operator", max_chars=80,
                                 help="Who performs this calibration (stored in the session manifest).")
        kind, preset, up = robot_choice("new")
        create = st.form_submit_button("Create session", type="primary", icon=":material/add:")
    if create:
        try:
            rd, src = robot_from(kind, preset, up)
            session, _ = services.create_wizard_session(WizardState(operator=operator.strip(), robot=rd,
                                                                    robot_source=src))
            ui.open_session(session.id)
            st.rerun()
        except ValueError as exc:
            st.error(str(exc))

with tab_resume:
    rows = services.session_choices()
    if not rows:
        st.info("No sessions yet in the archive.")
    else:
        labels = {r["id"]: (f"{r['id']} · {r.get('status') or 'broken'} · {r.get('operator') or '—'} · "
                            f"{r.get('robot') or '—'} · {r.get('n_samples') or 0} samples · "
                            f"{len(r.get('runs') or [])} run(s)") for r in rows}
        sid = st.selectbox("Session", list(labels), format_func=lambda k: labels[k], key="resume.id")
        broken = next((r.get("error") for r in rows if r["id"] == sid), None)
        if broken:
            st.error(f"This session folder has a problem: {broken}")
        if st.button("Open session", key="resume.open", icon=":material/folder_open:", disabled=bool(broken)):
            ui.open_session(sid)
            st.rerun()

if c.session is None:
    ui.next_button("session")
