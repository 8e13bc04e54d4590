"""Step 6 · Results: acceptance verdict, before/after metrics, per-sample errors (paper Fig. 5), calibrated DH
with deltas and standard deviations, what the data determine; downloads (RESULT.json, robot JSON, CSV, HTML)."""

from __future__ import annotations

import streamlit as st

from app import figures, report, services, ui
from app.state import verdict
from robocal.io import DataFormatError

c = ui.ctx()
if not ui.page_header("results"):
    st.stop()
assert c.session is not None
session = c.session
s = c.state

runs = services.list_results(session)
if st.session_state.get("results.run") not in runs:
    st.session_state["results.run"] = runs[-1]
run = st.selectbox("Calibration run", runs, key="results.run", help="newest last")
try:
    res = services.load_result(session, run)
except (OSError, ValueError) as exc:
    st.error(f"results/{run}.json cannot be read: {exc}")
    st.stop()

t = services.test_rmse(res)
ok, sentence = verdict(t, s.threshold_mm)
(st.warning if ok is None else st.success if ok else st.error)(
    sentence, icon=":material/help:" if ok is None else ":material/verified:" if ok else ":material/cancel:")
if res.get("stopped_by_operator") or int(res.get("status", 1)) < 0:
    st.warning(f"The solver did not finish normally ({res.get('message')}); this is its best point so far.")

m = res.get("metrics", {})
before = (m.get("before") or {}).get("rmse_mm")
cols = st.columns(4)
cols[0].metric("before: RMSE (mm)", f"{before:.3f}" if before is not None else "—")
cols[1].metric("after: test RMSE (mm)", f"{t:.3f}" if t is not None else "—",
               delta=f"{t - before:+.3f} mm" if t is not None and before is not None else None, delta_color="inverse")
cols[2].metric("after: test MAX (mm)", f"{(m.get('test') or {}).get('max_mm', float('nan')):.3f}")
cols[3].metric("iterations · time", f"{res.get('iterations')} · {float(res.get('time_s') or 0):.2f} s")
st.dataframe(services.metrics_table(res), hide_index=True, width="stretch")
st.plotly_chart(figures.residual_figure(res, s.threshold_mm), key="results.fig5", width="stretch")

glitches = [i for i in res.get("data_issues", []) if i.get("kind") == "glitch"]
if glitches:
    st.warning(f"{len(glitches)} sample(s) look like gross reading errors (cable residual beyond 5 robust σ after the "
               "fit): re-measure these poses now and calibrate again. They are listed, not dropped.",
               icon=":material/replay:")
    st.dataframe(services.glitch_table(glitches), hide_index=True, width="stretch", key="results.glitches")

st.subheader("What the data determine")
st.markdown(str(res.get("summary", "")))
ident = res.get("identifiability") or {}
with st.expander("Identifiability report", expanded=False):
    st.markdown(str(ident.get("report_markdown", "")))
fixed = res.get("fixed_parameters") or []
if fixed:
    st.caption("Kept at nominal: " + ", ".join(str(d["name"]) for d in fixed))

st.subheader("Calibrated DH parameters")
st.caption("Per joint: calibrated value, delta from nominal and standard deviation (deg, mm); "
           "empty std = parameter fixed at nominal.")
st.dataframe(services.dh_frame(res), hide_index=True, width="stretch")
st.plotly_chart(figures.dh_delta_figure(res), key="results.dh", width="stretch")

if len(runs) > 1:
    st.subheader("All runs of this session")
    st.dataframe(services.runs_table(session, s.threshold_mm), hide_index=True, width="stretch")

st.subheader("Downloads")
robot = s.robot_model()
d1, d2, d3, d4 = st.columns(4)
d1.download_button("RESULT.json", services.result_json_bytes(res), file_name=f"{session.id}-{run}-RESULT.json",
                   mime="application/json", key="dl.result", icon=":material/data_object:")
try:
    d2.download_button("Calibrated robot JSON", services.robot_json_bytes(res, robot, run),
                       file_name=f"{session.id}-{run}-robot.json", mime="application/json", key="dl.robot",
                       icon=":material/precision_manufacturing:")
except (KeyError, ValueError) as exc:
    d2.error(f"robot JSON unavailable: {exc}")
try:
    loaded = services.load_session_data(session, s)
    if loaded is not None:
        ds = loaded.ds.plane_subset([p for p in loaded.ds.planes if p in {a for an in res.get("anchors", [])
                                                                              for a in an.get("planes", [])}])
        d3.download_button("Predictions CSV", services.predictions_csv_bytes(res, ds),
                           file_name=f"{session.id}-{run}-predictions.csv", mime="text/csv", key="dl.csv",
                           icon=":material/table:")
except (DataFormatError, KeyError, ValueError, OSError) as exc:
    d3.error(f"CSV unavailable: {exc}")


key = ("report", run, str(session.results_dir / f"{run}.json"), float(res.get("time_s") or 0), s.threshold_mm,
       s.operator)
cache = st.session_state.setdefault("results.html_cache", {})
if key not in cache:
    cache.clear()
    cache[key] = report.build_report(res, run=run, session_id=session.id, operator=s.operator,
                                     threshold_mm=s.threshold_mm).encode("utf-8")
d4.download_button("HTML report", cache[key], file_name=f"{session.id}-{run}-report.html", mime="text/html",
                   key="dl.html", icon=":material/description:")
ui.next_button("results", "Next: 7 · Archive")
