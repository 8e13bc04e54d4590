"""Step 6 · Results: acceptance verdict, before/after metrics, per-sample errors (paper Fig. 5), calibrated DH
with deltas and standard deviations, what the data determine; downloads (RESULT.json, robot JSON, CSV, HTML)."""

from __future__ import annotations

import streamlit as st

from app import figures, report, services, ui
from app.state import verdict
from robocal import report as rpt
from robocal.io import DataFormatError
from robocal.render import Block, Bullets, Table, fmt, md_escape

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
    typed = services.typed_result(res, run)
except (OSError, ValueError) as exc:
    st.error(f"results/{run}.json cannot be read: {exc}")
    st.stop()


def show(blocks: tuple[Block, ...], key: str) -> None:
    """Renderer blocks on the page: tables as dataframes, paragraphs by tone."""
    for i, b in enumerate(blocks):
        if isinstance(b, Table):
            st.dataframe(services.table_frame(b), hide_index=True, width="stretch", key=f"{key}.{i}")
        elif isinstance(b, Bullets):
            st.markdown("\n".join(f"- {md_escape(x)}" for x in b.items))
        elif b.tone == "plain":
            st.markdown(md_escape(b.text))
        else:
            {"good": st.success, "bad": st.error, "warn": st.warning, "info": st.info}[b.tone](b.text)


t = typed.test_rmse_mm
ok, sentence = verdict(t, s.threshold_mm)
(st.warning if ok is None else st.success if ok else st.error)(
    sentence, icon=":material/help:" if ok is None else ":material/verified:" if ok else ":material/cancel:")
doc = rpt.document(typed, run=run)
verdict_section = doc.section("verdict")
assert verdict_section is not None
show(verdict_section.blocks, "results.verdict")
if typed.stopped_by_operator or typed.status < 0:
    st.warning(f"The solver did not finish normally ({rpt.solver_words(typed.status, typed.stopped_by_operator)}); "
               "this is its best point so far.")

before = typed.before_rmse_mm
test_max = typed.metrics.test.max_mm if typed.metrics.test is not None else None
cols = st.columns(4)
cols[0].metric("before: RMSE (mm)", fmt(before))
cols[1].metric("after: test RMSE (mm)", fmt(t),
               delta=f"{t - before:+.3f} mm" if t is not None and before is not None else None, delta_color="inverse")
cols[2].metric("after: test MAX (mm)", fmt(test_max))
cols[3].metric("iterations · time", f"{typed.iterations} · {typed.time_s:.2f} s")
st.dataframe(services.metrics_table(typed), hide_index=True, width="stretch")
st.caption(rpt.accuracy_text(typed))
st.plotly_chart(figures.residual_figure(res, s.threshold_mm), key="results.fig5", width="stretch")

glitches = typed.glitches
if glitches:
    st.warning(f"{len(glitches)} sample(s) look like gross reading errors (cable error far beyond the typical scatter "
               "after the fit): re-measure these poses now and calibrate again. They are listed, not dropped.",
               icon=":material/replay:")
    st.dataframe(services.glitch_table(glitches), hide_index=True, width="stretch", key="results.glitches")

for name in ("model", "dh"):  # what the data determine; the DH table (or that nothing changed)
    section = doc.section(name)
    assert section is not None
    st.subheader(section.title)
    show(section.blocks, f"results.{name}")
    for note in section.notes:
        st.caption(note)
if typed.corrected:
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
        fitted = {pl for an in typed.anchors for pl in an.planes}
        ds = loaded.ds.plane_subset([p for p in loaded.ds.planes if p in fitted])
        d3.download_button("Predictions CSV", services.predictions_csv_bytes(res, ds),
                           file_name=f"{session.id}-{run}-predictions.csv", mime="text/csv", key="dl.csv",
                           icon=":material/table:")
except (DataFormatError, KeyError, ValueError, OSError) as exc:
    d3.error(f"CSV unavailable: {exc}")


key = ("report", run, str(session.results_dir / f"{run}.json"), typed.time_s, s.threshold_mm, s.operator)
cache = st.session_state.setdefault("results.html_cache", {})
if key not in cache:
    cache.clear()
    cache[key] = report.build_report(typed, run=run, session_id=session.id, operator=s.operator,
                                     threshold_mm=s.threshold_mm).encode("utf-8")
d4.download_button("HTML report", cache[key], file_name=f"{session.id}-{run}-report.html", mime="text/html",
                   key="dl.html", icon=":material/description:")
ui.next_button("results", "Next: 7 · Archive")
