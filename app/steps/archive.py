"""Step 7 · Archive: all sessions with status and figures; open one in the embedded Rerun web viewer, download
its recording or the whole session, resume it, or archive it (read-only)."""

from __future__ import annotations

import pandas as pd
import streamlit as st

import sessions as store
from app import figures, services, ui, viewer_service
from app.state import first_open_step, graded_threshold, step_status

c = ui.ctx()
ui.page_header("archive")

rows = services.archive_rows()
if not rows:
    st.info("No sessions yet.")
    st.stop()
table = pd.DataFrame(rows)
if table["error"].isna().all():
    table = table.drop(columns=["error"])
else:
    table["error"] = table["error"].fillna("")
table["created"] = [str(v)[:16].replace("T", " ") if isinstance(v, str) else v for v in table["created"]]
table["best test RMSE (mm)"] = [f"{v:.3f}" if isinstance(v, (int, float)) and v == v else "—"
                                for v in table["best test RMSE (mm)"]]
table = table.astype(object).where(table.notna(), "—")
order = [c for c in ("id", "status", "acceptance", "best test RMSE (mm)", "runs", "data", "operator", "robot",
                     "created", "error") if c in table.columns]  # what a technician looks for first, on the left
st.dataframe(table, hide_index=True, width="stretch", height=min(420, 38 + 35 * len(rows)), column_order=order,
             column_config={"id": st.column_config.TextColumn("session", pinned=True),
                            "status": st.column_config.TextColumn("status", width="small"),
                            "created": st.column_config.TextColumn("created", width="small"),
                            "operator": st.column_config.TextColumn("operator", width="small"),
                            "robot": st.column_config.TextColumn("robot", width="small"),
                            "acceptance": st.column_config.TextColumn("acceptance", width="small"),
                            "best test RMSE (mm)": st.column_config.TextColumn("best held-out error (mm)"),
                            "runs": st.column_config.TextColumn("runs", width="medium")})

ids = [r["id"] for r in rows]
default = c.session.id if c.session is not None and c.session.id in ids else ids[0]
if st.session_state.get("archive.id") not in ids:
    st.session_state["archive.id"] = default
sid = st.selectbox("Session", ids, key="archive.id")
row = next(r for r in rows if r["id"] == sid)
if row.get("error"):
    st.error(f"This session folder has a problem: {row['error']}")
    st.stop()
session = store.open_session(sid)
state = services.load_state(session)
runs = services.list_results(session)

a, b, d, e = st.columns(4)
if a.button("Resume this session", key="archive.resume", type="primary", icon=":material/play_arrow:"):
    ui.open_session(sid)
    nc = ui.refresh()
    target = first_open_step(step_status(nc.state, nc.progress))
    st.switch_page(ui.page_for(target), query_params={"session": sid})
if b.button("Open in the Rerun viewer", key="archive.viewer", icon=":material/view_in_ar:"):
    try:
        with st.spinner("Writing the recording and starting the viewer …"):
            try:
                loaded = services.load_session_data(session, state)
            except (ValueError, OSError):
                loaded = None
            st.session_state["archive.viewer_url"] = viewer_service.open_viewer(
                session, loaded, uploaded=state.source == "upload")
            st.session_state["archive.viewer_sid"] = sid
    except (RuntimeError, OSError, ValueError) as exc:
        st.error(f"The Rerun viewer could not start: {exc}")
if d.button("Prepare the recording (.rrd)", key="archive.prep_rrd", icon=":material/movie:"):
    try:
        try:
            loaded_r = services.load_session_data(session, state)
        except (ValueError, OSError):
            loaded_r = None
        rrd = viewer_service.build_recording(session, loaded_r, uploaded=state.source == "upload")
        st.session_state["archive.rrd"] = (sid, rrd.read_bytes())
    except (RuntimeError, OSError, ValueError) as exc:
        st.error(f"The recording could not be written: {exc}")
if e.button("Prepare the session archive (.zip)", key="archive.prep_zip", icon=":material/folder_zip:"):
    try:
        st.session_state["archive.zip"] = (sid, store.export_zip(session).read_bytes())
    except (OSError, ValueError, TimeoutError) as exc:
        st.error(f"The session could not be exported: {exc}")
rrd_ready = st.session_state.get("archive.rrd")
if rrd_ready and rrd_ready[0] == sid:
    d.download_button("Download recording.rrd", rrd_ready[1], file_name=f"{sid}.rrd", mime="application/octet-stream",
                      key="archive.rrd_dl", on_click="ignore", icon=":material/download:")
zip_ready = st.session_state.get("archive.zip")
if zip_ready and zip_ready[0] == sid:
    e.download_button("Download session.zip", zip_ready[1], file_name=f"{sid}.zip", mime="application/zip",
                      key="archive.zip_dl", on_click="ignore", icon=":material/download:")

url = st.session_state.get("archive.viewer_url")
if url and st.session_state.get("archive.viewer_sid") == sid and viewer_service.current() is not None:
    st.caption(f"Rerun viewer served locally at {url.split('?')[0]} (it runs on this machine; it stops by itself "
               f"about {viewer_service.IDLE_S:.0f} s after this page is closed or left).")
    st.iframe(url, height=640)

    @st.fragment(run_every=viewer_service.TOUCH_EVERY_S)
    def keep_viewer() -> None:
        """While this page is open in a browser, the viewer is in use (see viewer_service: idle stop)."""
        if not viewer_service.touch():
            st.caption("The viewer was stopped while nobody looked at it; open it again above.")

    keep_viewer()

typed_runs, damaged = services.load_typed_results(session)
for run, why in damaged.items():  # one damaged result file is shown as damaged; the rest of the page works
    st.warning(f"Run {run}: the result file is damaged and is left out ({why}).", icon=":material/warning:")
if typed_runs:
    st.dataframe(services.runs_table(session, state.threshold_mm, typed_runs), hide_index=True, width="stretch")
    best, best_result = min(typed_runs, key=lambda nr: nr[1].test_rmse_mm or float("inf"))
    try:
        st.caption(f"Best run: {best} (lowest held-out cable-length error).")
        st.plotly_chart(figures.residual_figure(best_result, graded_threshold(best_result, state.threshold_mm)),
                        key="archive.fig", width="stretch")
    except (KeyError, TypeError, ValueError) as exc:
        st.warning(f"Run {best}: its residuals cannot be drawn ({type(exc).__name__}: {exc}).")
elif not runs:
    st.caption("No calibration runs in this session yet.")

if state.status != "archived":
    with st.expander("Archive this session (read-only from then on)"):
        if st.button("Archive", key="archive.archive", icon=":material/inventory_2:"):
            store.archive_session(session)
            st.rerun()

