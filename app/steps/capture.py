"""Step 3 · Capture: file upload, the simulated rig or serial devices; sample table with flags and exclude
toggles; 3D view of the captured TCP points and planes."""

from __future__ import annotations

import time

import numpy as np
import streamlit as st

import sessions as store
from app import figures, rig_service, services, ui
from app.state import MIN_SAMPLES, PlaneSpec
from drivers import RigConfigError
from robocal.io import DataFormatError

c = ui.ctx()
if not ui.page_header("capture"):
    st.stop()
assert c.session is not None
session = c.session
s = c.state

LINE_HELP = "the row as your spreadsheet or editor shows it (header counted; the Excel row number for workbooks)"
SOURCE_LABELS = {"upload": "File upload (CSV / HSR-P XLSX)", "sim": "Simulated rig", "serial": "Serial devices"}
ui.bound(st.radio, "Data source", "source", options=list(SOURCE_LABELS), format_func=lambda k: SOURCE_LABELS[k],
         horizontal=True)
s = ui.ctx().state


# --------------------------------------------------------------------------------------------- rig panel
def adopt_rig_planes(svc: rig_service.RigService) -> None:
    labels = svc.cfg.plane_labels
    if labels and set(labels) != set(s.plane_labels()):
        planes = tuple(PlaneSpec(p.label, float(p.tilt_deg or 0.0)) for p in svc.cfg.planes)
        services.save_fields(session, planes=planes)
        ui.flash(f"Planes taken from the rig configuration: {', '.join(labels)} (check them in step 2).", "info")


def rig_panel(svc: rig_service.RigService) -> None:
    top = st.columns([4, 1])
    top[0].success(f"Connected: {svc.name} ({'simulated' if svc.kind == 'sim' else 'serial'})",
                   icon=":material/sensors:")
    if top[1].button("Disconnect", key="rig.disconnect", icon=":material/link_off:"):
        rig_service.disconnect(session)
        st.rerun()
    live_on = st.toggle("Live readings", value=True, key="rig.live")
    n_at_render = store.sample_count(session)
    st.session_state["rig.count"] = n_at_render

    @st.fragment(run_every=0.5 if live_on else None)
    def live() -> None:
        r = svc.poll()
        cols = st.columns([2, 2, 3])
        cols[0].metric("cable L (mm)", "—" if r.L_mm is None else f"{r.L_mm:.3f}")
        cols[1].metric("dial D (mm)", "—" if r.D_mm is None else f"{r.D_mm:.4f}")
        if r.error:
            cols[2].markdown(f":red[● {r.error}]")
        elif r.busy:
            cols[2].markdown(":blue[● capturing…]")
        else:
            cols[2].markdown(":green[● settled]" if r.settled else ":orange[● not settled]")
            if r.spread:
                cols[2].caption(f"spread over 2 s: L {r.spread['L_mm']:.3f} mm, D {r.spread['D_mm']:.4f} mm, "
                                f"joints {r.spread['q_deg']:.4f}°")
        st.caption("joints (deg): " + ("typed at capture" if r.q_deg is None else
                                       "  ".join(f"q{i + 1} {v:.3f}" for i, v in enumerate(r.q_deg))))
        job = svc.job
        if job is not None:
            done = job.done_before + job.captured + job.failed
            st.progress(min(done / max(job.total, 1), 1.0),
                        text=f"{job.captured} captured now, {job.done_before} before, {job.failed} failed "
                             f"of {job.total} planned poses" + (" — finished" if job.finished else ""))
            for line in job.log[-3:]:
                st.caption(line)
            if job.summary:
                st.caption(job.summary)
        n = store.sample_count(session)
        last = st.session_state.get("rig.last_full", 0.0)
        finished = job is not None and job.finished and not st.session_state.get(f"rig.job_seen.{id(job)}")
        if finished:
            st.session_state[f"rig.job_seen.{id(job)}"] = True
        # a finished job always redraws the page (its buttons were drawn disabled while it ran), even when the
        # last periodic redraw already showed its final sample count
        if finished or (n != st.session_state.get("rig.count") and time.monotonic() - last > 3.0):
            st.session_state["rig.last_full"] = time.monotonic()
            st.rerun()

    live()
    job = svc.job
    running = job is not None and job.running
    if svc.can_move:
        a, b, d = st.columns([2, 2, 2])
        with a:
            ui.bound(st.number_input, "Poses to plan and capture", "n_poses", min_value=3, max_value=2000, step=3,
                     cast=int)
        with b:
            st.write("")
            if st.button("Capture planned poses", key="rig.capture_planned", type="primary", disabled=running or
                         c.readonly, icon=":material/play_arrow:"):
                try:
                    poses = svc.plan(int(ui.ctx().state.n_poses), seed=int(s.sim_seed))
                    svc.start_capture(session, poses)
                    st.rerun()
                except ValueError as exc:
                    st.error(str(exc))
        with d:
            st.write("")
            if st.button("Stop capture", key="rig.stop", disabled=not running, icon=":material/stop:"):
                assert job is not None
                job.stop.set()
        with st.expander("Capture poses from a POSES.csv (the selection of step 4, or the next measurement planned "
                         "in step 6)"):
            pf = st.file_uploader("POSES.csv: q1..q6 (deg), plane, pose_id", type=["csv", "txt"], key="rig.poses")
            if pf is not None and st.button("Capture these poses", key="rig.capture_file", type="primary",
                                            disabled=running or c.readonly, icon=":material/play_arrow:"):
                try:
                    poses = rig_service.poses_from_upload(pf.getvalue(), pf.name)
                    unknown = sorted({p.plane for p in poses} - set(s.plane_labels()))
                    if unknown:
                        raise ValueError(f"{pf.name}: plane(s) {', '.join(unknown)} are not configured in step 2")
                    svc.start_capture(session, poses)
                    st.rerun()
                except ValueError as exc:
                    st.error(str(exc))
    with st.form("capture_here"):
        st.markdown("**Capture one settled sample at the current pose**")
        plane = st.selectbox("Plane touched", list(s.plane_labels()), key="rig.plane")
        qtext = ""
        if svc.manual_joints:
            qtext = st.text_input("Joint values from the pendant q1..q6 (deg, space separated)", key="rig.q")
        go = st.form_submit_button("Capture sample", disabled=running or c.readonly, icon=":material/add_a_photo:")
    if go:
        try:
            qm = None
            if svc.manual_joints:
                parts = qtext.replace(",", " ").split()
                if len(parts) != 6:
                    raise ValueError(f"enter six joint values, got {len(parts)}")
                qm = tuple(float(v) for v in parts)
            smp = svc.capture_here(session, str(plane), qm)
            ui.flash(f"Captured {smp.pose_id}: L {smp.L_mm:.3f} mm, D {smp.D_mm:.4f} mm", "success")
            st.rerun()
        except ValueError as exc:
            st.error(str(exc))


# ----------------------------------------------------------------------------------------------- sources
if s.source == "upload":
    ui.bound(st.toggle, "Exclude flagged outliers and duplicates on import", "exclude_outliers")
    up = st.file_uploader("Measurement file: columns q1..q6 (deg), L, D (mm), plane; or the HSR-P workbook "
                          "(one sheet per plane)", type=["csv", "tsv", "txt", "xlsx", "xlsm"], key="capture.upload",
                          disabled=c.readonly)
    if up is not None:
        sig = f"{up.name}:{up.size}:{getattr(up, 'file_id', '')}"
        if st.session_state.get("capture.upload.sig") != sig:
            st.session_state["capture.upload.sig"] = sig
            st.session_state.pop("capture.upload.error", None)
            try:
                with st.spinner(f"Reading {up.name} …"):
                    _, _, notices = services.import_upload(session, up.name, up.getvalue())
                for n in notices:
                    ui.flash(n, "info")
                st.session_state["capture.table.v"] = st.session_state.get("capture.table.v", 0) + 1
                st.rerun()
            except (DataFormatError, ValueError, OSError) as exc:
                msg = str(exc)
                msg = msg[len(up.name) + 2:] if msg.startswith(f"{up.name}: ") else msg  # the name is said once
                st.session_state["capture.upload.error"] = f"{up.name} cannot be used: {msg}"
    if st.session_state.get("capture.upload.error"):
        st.error(st.session_state["capture.upload.error"], icon=":material/error:")
    if s.upload_file:
        st.caption(f"Data of this session: `{s.upload_file}` (kept in the session folder).")
elif s.source == "sim":
    svc = rig_service.get_rig(session)
    if svc is None or svc.kind != "sim":
        st.markdown("A simulated rig: the real Modbus RTU and line drivers talk to simulated devices on "
                    "pseudo-terminals; the hidden true robot is the session's robot with random "
                    "kinematic errors: DH errors and 0.2–0.4° axis tilts at its nominally parallel joints "
                    "(`robocal.sim.make_rig(seed, robot)`).")
        a, b = st.columns(2)
        with a:
            ui.bound(st.number_input, "Simulator seed", "sim_seed", min_value=0, max_value=10_000, step=1, cast=int)
        with b:
            ui.bound(st.slider, "Injected fault rate", "sim_faults", min_value=0.0, max_value=0.3, step=0.01)
        if st.button("Start the simulated rig", key="rig.start_sim", type="primary", icon=":material/power:",
                     disabled=c.readonly):
            try:
                with st.spinner("Starting the simulated devices …"):
                    svc = rig_service.connect_sim(session, ui.ctx().state.sim_seed, ui.ctx().state.sim_faults)
                adopt_rig_planes(svc)
                st.rerun()
            except (ValueError, OSError) as exc:
                st.error(f"The simulated rig could not start: {exc}")
    else:
        rig_panel(svc)
else:
    svc = rig_service.get_rig(session)
    if svc is None or svc.kind != "serial":
        st.markdown("Describe the devices in RIG.toml (see docs/rig-config.md). In Docker pass the adapters with "
                    "`--device /dev/ttyUSB0`.")
        with st.expander("Fill in from a form"):
            with st.form("rig_form"):
                a, b, d = st.columns(3)
                cable = a.text_input("Cable sensor port", "/dev/ttyUSB0", key="rigform.cable")
                dial = b.text_input("Dial indicator port", "/dev/ttyUSB0", key="rigform.dial")
                baud = d.selectbox("Baud rate", [9600, 19200, 38400, 57600, 115200], key="rigform.baud")
                joints = a.radio("Joint values", ["manual", "line"], key="rigform.joints",
                                 format_func=lambda k: "typed in the wizard" if k == "manual" else "controller link")
                rport = b.text_input("Robot controller port (controller link)", "/dev/ttyUSB1", key="rigform.robot")
                if st.form_submit_button("Write RIG.toml below"):
                    text = rig_service.rig_toml_from_form(
                        cable, dial, int(baud), joints, rport, s.robot_model().name,
                        [(p.label, p.tilt_deg) for p in s.planes])
                    services.save_fields(session, rig_toml=text)
                    st.rerun()
        ui.bound(st.text_area, "RIG.toml", "rig_toml", value=s.rig_toml or rig_service.rig_template(s.robot_model().name), height=300)
        if st.button("Connect", key="rig.connect_serial", type="primary", icon=":material/cable:", disabled=c.readonly):
            try:
                text = ui.ctx().state.rig_toml or rig_service.rig_template(s.robot_model().name)
                svc = rig_service.connect_serial(session, text)
                adopt_rig_planes(svc)
                st.rerun()
            except (RigConfigError, ValueError, OSError) as exc:
                st.error(str(exc))
    else:
        rig_panel(svc)

# ----------------------------------------------------------------------------------------------- samples
st.divider()
st.subheader("Samples")
c = ui.refresh()
s = c.state
try:
    loaded = services.load_session_data(session, s)
except (DataFormatError, OSError, ValueError) as exc:
    loaded = None
    st.error(f"The session's data cannot be read: {exc}")
if loaded is None:
    st.info(f"No samples yet: upload a file or capture from a rig (at least {MIN_SAMPLES} valid samples).")
else:
    ds = loaded.ds
    act = services.active_dataset(loaded, s.excluded)
    n_excl = len(ds) - len(act)
    cols = st.columns(4)
    cols[0].metric("valid samples", len(ds))
    cols[1].metric("excluded by you", n_excl)
    cols[2].metric("rejected on import", len(loaded.rejected))
    cols[3].metric("used", len(act))
    if c.progress.plane_mismatch:
        st.warning(f"Samples on planes {', '.join(c.progress.plane_mismatch)} are not configured in step 2.")
        new = services.adopt_planes(s.planes, ds.planes)
        if new is not None and st.button("Use the data's planes", key="capture.adopt", disabled=c.readonly):
            services.save_fields(session, planes=new)
            st.rerun()
    if len(act) < MIN_SAMPLES:
        st.warning(services.min_samples_message(len(act)))
    summary = services.issue_summary(ds)
    src = s.upload_file or "the data"
    for i in (i for i in ds.issues if i.row == 0):  # file-level: units, number format
        st.warning(f"{src}{', column ' + i.column if i.column else ''}: {i.message}")
    rejected = [i for i in ds.issues if i.excluded and i.row > 0 and i.kind == "invalid"]
    if rejected:
        st.warning(f"{len(rejected)} row(s) of {src} could not be read and are left out: "
                   + "; ".join(i.message for i in rejected[:3]) + (" …" if len(rejected) > 3 else "")
                   + " — the import report below lists every issue.", icon=":material/warning:")
    if summary:
        with st.expander(f"Import report: {sum(summary.values())} issue(s) — "
                         + ", ".join(f"{v} {k}" for k, v in summary.items())):
            st.dataframe(services.import_issue_table(ds), hide_index=True, width="stretch", height=240,
                         column_config={"line": st.column_config.NumberColumn("line", help=LINE_HELP, pinned=True),
                                        "details": st.column_config.TextColumn("details", width="large")})
    flagged = services.flagged_keys(loaded)
    b1, b2, _ = st.columns([2, 2, 4])
    ver = st.session_state.get("capture.table.v", 0)
    if b1.button(f"Exclude all {len(flagged)} flagged rows", key="capture.exclude_flagged",
                 disabled=not flagged or c.readonly):
        services.save_fields(session, excluded=tuple(sorted(set(s.excluded) | set(flagged))), selection_done=False)
        st.session_state["capture.table.v"] = ver + 1
        st.rerun()
    if b2.button("Include all rows", key="capture.include_all", disabled=not s.excluded or c.readonly):
        services.save_fields(session, excluded=(), selection_done=False)
        st.session_state["capture.table.v"] = ver + 1
        st.rerun()
    df = services.sample_table(loaded, s)
    num = {f"q{i}": st.column_config.NumberColumn(f"q{i} (deg)", format="%.3f", width="small") for i in range(1, 7)}
    edited = st.data_editor(
        df, key=f"capture.table.{loaded.origin}.{len(ds)}.{ver}", hide_index=True, width="stretch", height=360,
        disabled=[col for col in df.columns if col != "exclude"],
        column_config={
            "exclude": st.column_config.CheckboxColumn("exclude", help="leave this sample out of the calibration",
                                                       pinned=True, width="small"),
            "sheet": st.column_config.TextColumn("sheet", pinned=True, width="small"),
            "line": st.column_config.NumberColumn("line", help=LINE_HELP, pinned=True, width="small"),
            "plane": st.column_config.TextColumn("plane", width="small"),
            **num,
            "L": st.column_config.NumberColumn("L (mm)", format="%.3f", width="small", help="cable length"),
            "D": st.column_config.NumberColumn("D (mm)", format="%.4f", width="small", help="dial reading"),
            "flags": st.column_config.TextColumn("validation flags", width="medium",
                                                 help="what the import found on this row (hover to read it all)"),
            "key": None,
        },
        column_order=["exclude", *(["sheet"] if "sheet" in df.columns else []), "line", "plane", "flags",
                      *[f"q{i}" for i in range(1, 7)], "L", "D"],
    )
    new_excl = tuple(sorted(str(k) for k in edited.loc[edited["exclude"], "key"].tolist()))
    if new_excl != tuple(sorted(s.excluded)) and not c.readonly:
        services.save_fields(session, excluded=new_excl, selection_done=False)
        st.rerun()
    robot = s.robot_model()
    excl_mask = np.isin(loaded.keys, np.asarray(list(s.excluded), dtype=str))
    st.plotly_chart(figures.tcp_figure(ds, robot, s.planes, excluded=excl_mask), key="capture.3d", width="stretch")
    st.markdown("**Plane check** — where the dial touched each plane (the tool point moved back along the tool axis "
                "by the dial reading, with the nominal kinematics)")
    check = services.plane_check(act, robot, s.planes)
    st.dataframe(check.table, hide_index=True, width="stretch",
                 column_config={"check": st.column_config.TextColumn("check", width="large")})
    for msg in check.conflicts:
        st.warning(msg, icon=":material/warning:")
    if check.fitted is not None:
        diff = [f"{f.label} {f.tilt_deg:g}°" for f, p in zip(check.fitted, s.planes, strict=True)
                if abs(f.tilt_deg - p.tilt_deg) > services.TILT_OFFER_DEG]
        st.info("The planes' orientation fitted to the data differs from the tilts set in step 2 ("
                + ", ".join(diff) + "). The set tilts are only starting values for the fit and the drawings; "
                "using the fitted ones changes no result.", icon=":material/straighten:")
        if st.button("Use the fitted tilts", key="capture.fitted_tilts", disabled=c.readonly):
            services.save_fields(session, planes=check.fitted)
            ui.flash("Plane tilts set from the data: " + ", ".join(diff) + ".", "success")
            st.rerun()
    if s.source == "upload" and not c.readonly:  # an uploaded file's data are complete: step 4's model choice
        services.prefetch_model_choice(act, robot, s, session.id)  # is made while the operator reads on

ui.next_button("capture")
