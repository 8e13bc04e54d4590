"""Step 6 · Results: the verdict in one of three plain outcomes (the shared renderer, robocal.report) and the
acceptance test as graded when the run finished; why no correction is supported and the next measurement planned;
the MCS run next to the calibration on all samples; errors, predicted accuracy and its map; gross reading errors
(exclude and recalibrate in one click, re-measure where a rig is connected); what the data determine; the DH
table; exports a controller can use (URDF, joint offsets, compensated program); downloads."""

from __future__ import annotations

from typing import Any

import streamlit as st

import sessions as store
from app import advice, export_service, figures, report, rig_service, services, ui, worker
from app.state import graded_threshold, run_verdict
from robocal import report as rpt
from robocal.accuracy import predict_tcp
from robocal.io import DataFormatError
from robocal.render import Block, Bullets, Table, fmt, md_escape, md_table

c = ui.ctx()
if not ui.page_header("results"):
    st.stop()
assert c.session is not None
session = c.session
s = c.state

runs = services.list_results(session)
job = worker.get_worker(session)
if job is not None and not job.running and st.session_state.get("results.job") != id(job):
    st.session_state["results.job"] = id(job)  # a job finished since this page was last drawn: show its main run
    done = job.snapshot()
    main = next((r for r in done.finished if done.roles.get(r) == "main"), None)
    if main in runs and runs[-1] in done.finished:  # its runs are the newest: its main run, not the reference
        st.session_state["results.run"] = main
if st.session_state.get("results.run") not in runs:
    st.session_state["results.run"] = runs[-1]
labels = {r: services.run_label(session, r) for r in runs}
run = st.selectbox("Calibration run", runs, key="results.run", format_func=lambda r: labels[r],
                   help="Newest last. Every click on 'Run calibration' makes new runs; earlier ones are kept.")
try:
    res = services.load_result(session, run)
    typed = services.typed_result(res, run)
except (OSError, ValueError) as exc:
    st.error(f"results/{run}.json cannot be read: {exc}")
    st.stop()
robot = s.robot_model()
try:
    loaded = services.load_session_data(session, s)
except (DataFormatError, OSError, ValueError):
    loaded = None
fitted_planes = [p.label for p in typed.planes]
ds = loaded.ds.plane_subset([p for p in loaded.ds.planes if p in fitted_planes]) if loaded is not None else None
lines = services.line_map(loaded.ds) if loaded is not None else {}


def show(blocks: tuple[Block, ...], key: str) -> None:
    """Renderer blocks on the page: tables as dataframes (tables of sentences as markdown, so that they wrap),
    paragraphs by tone."""
    for i, b in enumerate(blocks):
        if isinstance(b, Table) and any(len(cell) > 60 for row in b.rows for cell in row):
            st.markdown(md_table(b))
        elif isinstance(b, Table):
            st.dataframe(services.table_frame(b), hide_index=True, width="stretch", key=f"{key}.{i}")
        elif isinstance(b, Bullets):
            st.markdown("\n".join(f"- {md_escape(x)}" for x in b.items))
        elif b.tone == "plain":
            st.markdown(md_escape(b.text))
        else:
            {"good": st.success, "bad": st.error, "warn": st.warning, "info": st.info}[b.tone](b.text)


# ------------------------------------------------------------------------------------------------ verdict
o = rpt.outcome(typed)
icon = {"corrected": ":material/verified:", "nominal": ":material/info:", "setup": ":material/report:"}[o.kind]
{"good": st.success, "info": st.info, "bad": st.error}[o.tone](f"**{o.headline[0].upper() + o.headline[1:]}**",
                                                                 icon=icon)
st.markdown("\n".join(f"- {md_escape(x[0].upper() + x[1:])}" for x in (*o.reasons, *(f"Note: {n}" for n in o.notes))))
ok, sentence, thr = run_verdict(typed, s.threshold_mm)
graded = "" if abs(thr - s.threshold_mm) < 1e-12 else (
    f" (graded when the run finished; the threshold set in step 2 is now {s.threshold_mm:.3f} mm)")
setup_problem = o.kind == rpt.SETUP
box = st.warning if ok is None or setup_problem else st.error if not ok else st.success
box(sentence + graded, icon=":material/help:" if ok is None or setup_problem else ":material/check:" if ok else
    ":material/close:")
if typed.stopped_by_operator or typed.status < 0:
    st.warning(f"The solver did not finish normally ({rpt.solver_words(typed.status, typed.stopped_by_operator)}); "
               "this is its best point so far.")
cost = services.selection_cost(session, typed)
if cost is not None:
    st.info(cost.sentence(), icon=":material/compare_arrows:")
elif typed.reference_for is not None:
    st.caption(f"This run is the calibration on all samples, made for comparison with the selection run "
               f"{typed.reference_for}.")
check = typed.selection_check
if check is not None and not check.same and typed.exclusion is None:
    st.warning(f"This run was fitted on {check.run} poses, the selection of step 4 had {check.preview}: "
               "the data or settings changed after the selection was computed.")

# ------------------------------------------------------------------ why no correction, the next measurement
if not typed.corrected and ds is not None:
    st.subheader("Why no correction is supported, and what to measure next")
    anchor_said = any("anchor moved" in r for r in o.reasons)
    why = advice.why_no_correction(typed, ds, robot, anchor_said=anchor_said)
    if why:
        st.markdown("\n".join(f"- {md_escape(w)}" for w in why))
    pkey = ("results.plan", run, typed.time_s)
    if pkey not in st.session_state:
        try:
            st.session_state[pkey] = advice.next_measurement(typed, ds, robot)
        except ValueError as exc:
            st.session_state[pkey] = str(exc)
    plan: Any = st.session_state[pkey]
    if isinstance(plan, str):
        st.warning(f"The next measurement could not be planned: {plan}")
    else:
        st.info("**Next measurement, planned:** " + plan.sentence(), icon=":material/route:")
        p1, p2 = st.columns([2, 3])
        p1.download_button("Download the planned poses (POSES.csv)", plan.poses_csv(),
                           file_name=f"{session.id}-next-poses.csv", mime="text/csv", key="results.plan.dl", on_click="ignore",
                           icon=":material/download:")
        p2.caption(f"{len(plan.plan.q_deg)} poses, joint angles by inverse kinematics on the nominal robot, each "
                   "reachable and inside the dial's stroke. In step 3, a connected rig captures them with "
                   "'Capture poses from a POSES.csv'; the prediction assumes "
                   f"{plan.plan.assumptions.get('noise', 'the stated sensor noise')}.")

# ----------------------------------------------------------------------------------------- errors, accuracy
st.subheader("Errors and predicted accuracy")
t = typed.test_rmse_mm
before = typed.before_rmse_mm
acc = typed.accuracy
cols = st.columns(4)
cols[0].metric("before: held-out error (mm)", fmt(before), help="cable-length RMS error with the nominal kinematics "
               "(the set-up fitted on the training samples)")
cols[1].metric("after: held-out error (mm)", fmt(t),
               delta=f"{t - before:+.3f} mm" if t is not None and before is not None and abs(t - before) >= 5e-4
               else None, delta_color="inverse",
               help="cable-length RMS error of the calibrated model on samples the fit did not use")
cols[2].metric("predicted tool-point error (mm)", fmt(acc.tcp_rms_mm) if acc is not None and acc.tcp_rms_mm is not None
               else "—", help="1σ RMS over the measured poses, from the parameter covariance; — when the data "
                              "determine no kinematic parameter (see below)")
cols[3].metric("iterations · time", f"{typed.iterations} · {typed.time_s:.1f} s",
               help="iterations of the final solve (as RESULT.json counts them) and the run's time")
st.dataframe(services.metrics_table(typed), hide_index=True, width="stretch")
st.caption(rpt.accuracy_text(typed))
adequacy = rpt.adequacy_text(typed)  # does the model explain every residual block (robocal.adequacy)
if adequacy is not None:
    (st.warning if adequacy[1] == "warn" else st.caption)(adequacy[0])
if acc is not None and acc.tcp_rms_mm is not None and ds is not None and len(ds):
    try:
        p, sig = predict_tcp(res, ds.q_deg)
    except ValueError as exc:
        st.caption(f"The accuracy map cannot be drawn: {exc}")
    else:
        if sig is not None:
            st.plotly_chart(figures.accuracy_map_figure(p, sig, ds.plane.tolist()), key="results.map",
                            width="stretch")
st.plotly_chart(figures.residual_figure(typed, thr, lines=lines), key="results.fig5", width="stretch")

# ---------------------------------------------------------------------------------------- reading errors
glitches = services.fit_glitches(typed, lines)
if glitches:
    n_train = sum(1 for g in glitches if g.part == "train" and not g.excluded)
    n_out = sum(1 for g in glitches if g.excluded)
    n_held = sum(1 for g in glitches if g.part != "train")
    how = [f"{n_out} were left out of this fit" if n_out else
           f"the robust fit gives the {n_train} training one(s) little or no weight (column “in the fit”)"
           if n_train else "", f"the {n_held} held-out one(s) are not scored" if n_held else ""]
    how_text = "; ".join(h for h in how if h)
    st.subheader("Gross reading errors")
    st.warning(f"{len(glitches)} sample(s) have a cable reading far off the fitted model (a snag or slack in the "
               "cable, a mistyped value, or the tool not settled on the plane). "
               + how_text[:1].upper() + how_text[1:] + ". They are listed here: nothing was dropped silently.",
               icon=":material/warning:")
    st.dataframe(services.table_frame(rpt.glitch_table(glitches)), hide_index=True, width="stretch",
                 key="results.glitches")
    g1, g2 = st.columns(2)
    if n_train and typed.exclusion is None and not c.readonly:
        if g1.button("Exclude the flagged samples and recalibrate", key="results.exclude", type="primary",
                     icon=":material/filter_alt_off:",
                     help="Runs the calibration again with the same settings, leaving out the samples it flags as "
                          "gross errors (refitting until no new one is flagged, at most 10 % of the samples)."):
            try:
                act = services.active_dataset(loaded, s.excluded) if loaded is not None else None
                if act is None:
                    raise ValueError("the session's samples cannot be read")
                selection = store.load_selection(session) if s.select_enabled else None
                worker.start_worker(session, act, robot, services.run_specs(s, exclude_outliers=True),
                                    s.threshold_mm, selection)
                st.switch_page(ui.page_for("calibrate"), query_params={"session": session.id})
            except ValueError as exc:
                st.error(str(exc))
    rig = rig_service.get_rig(session)
    if rig is not None and rig.can_move:
        if g2.button(f"Re-measure these {len(glitches)} poses now", key="results.remeasure",
                     icon=":material/replay:", disabled=c.readonly or (rig.job is not None and rig.job.running)):
            try:
                rig.start_capture(session, services.remeasure_poses(glitches))
                st.switch_page(ui.page_for("capture"), query_params={"session": session.id})
            except ValueError as exc:
                st.error(str(exc))
    elif s.source == "upload":
        g2.caption("These samples come from the uploaded file; to re-measure them, connect the rig in step 3.")
imports = services.import_issues(typed, lines)
if imports:
    with st.expander(f"What the import found ({len(imports)} issue(s): {sum(i.excluded for i in imports)} samples "
                     "left out)"):
        st.dataframe(services.table_frame(rpt.issues_table(imports)), hide_index=True, width="stretch",
                     key="results.imports")

# ------------------------------------------------------------------------ what the data determine, DH
doc = rpt.document(typed, run=run)
for name in ("model", "dh"):
    section = doc.section(name)
    if section is None:
        continue
    st.subheader(section.title)
    show(section.blocks, f"results.{name}")
    for note in section.notes:
        st.caption(note)
if typed.corrected:
    st.plotly_chart(figures.dh_delta_figure(typed), key="results.dh", width="stretch")

if len(runs) > 1:
    st.subheader("All runs of this session")
    st.dataframe(services.runs_table(session, s.threshold_mm), hide_index=True, width="stretch",
                 column_config={"run": st.column_config.TextColumn("run", pinned=True)})

# -------------------------------------------------------------------------------------------------- export
st.subheader("Export to the controller")
if not typed.corrected and o.kind == rpt.SETUP:
    st.info("Nothing to export: fix the set-up problem above and measure again before changing the controller — "
            "until then its DH table, zero offsets and programs stay as they are.", icon=":material/block:")
elif not typed.corrected:
    st.info("Nothing to export: this run kept the nominal kinematics, so the controller needs no change — its DH "
            "table, zero offsets and programs stay as they are.", icon=":material/block:")
else:
    st.caption("One robot: the URDF, the joint zero offsets, the DH table and the compensated program all carry the "
               "calibrated model as it is (`robocal export --gate K` exports only the significant changes, at a "
               "cost in accuracy). A rigid offset of the whole base frame, which a cable-and-dial rig cannot "
               "observe, is left out of the compensated program and named in every file.")
    e = st.columns(len(export_service.EXPORTS))
    for col, (fmt_name, (label, suffix, mime, what)) in zip(e, export_service.EXPORTS.items(), strict=True):
        try:
            col.download_button(label, export_service.export_file(res, s.robot, run, fmt_name),
                                file_name=f"{session.id}-{run}-{suffix}", mime=mime, key=f"results.export.{fmt_name}", on_click="ignore",
                                icon=":material/download:", help=what)
        except ValueError as exc:
            col.error(str(exc))
    with st.expander("Compensate a program (corrected joint targets)", expanded=False):
        st.markdown("Upload the program's targets as a CSV: joint targets **q1..q6** (deg, as taught on the "
                    "controller), or Cartesian targets **x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg** in the robot "
                    "base frame. The corrected file has, per target, the joints for which the calibrated robot "
                    "reaches the intended pose, the change per joint and what is left (mm, deg). Only what the "
                    "calibration measured is corrected: a rigid offset of the whole base frame stays at nominal.")
        up = st.file_uploader("Program targets (CSV)", type=["csv", "txt", "tsv"], key="results.targets")
        if up is not None:
            try:
                prog = export_service.compensate_upload(res, s.robot, run, up.getvalue(), up.name)
            except ValueError as exc:
                st.error(str(exc))
            else:
                comp = prog.comp
                if prog.failures:
                    st.error(f"{len(prog.failures)} of {len(prog.targets)} targets cannot be compensated, so no "
                             "corrected file is offered:\n\n" + "\n".join(f"- {md_escape(f)}"
                                                                           for f in prog.failures[:20]))
                else:
                    st.success(" ".join(prog.summary[:-1]), icon=":material/check_circle:")
                    if prog.summary:
                        st.info(prog.summary[-1], icon=":material/my_location:")
                    assert prog.corrected is not None
                    st.download_button("Download the corrected program (CSV)", prog.corrected,
                                       file_name=f"{up.name.rsplit('.', 1)[0]}-corrected.csv", mime="text/csv",
                                       key="results.corrected", on_click="ignore", icon=":material/download:")
                st.plotly_chart(figures.correction_figure(comp.rows.tolist(), comp.dq, comp.uncorrected_mm,
                                                          comp.residual_mm), key="results.correction",
                                width="stretch")

# ----------------------------------------------------------------------------------------------- downloads
st.subheader("Downloads")
d1, d2, d3, d4 = st.columns(4)
d1.download_button("RESULT.json", services.result_json_bytes(res), file_name=f"{session.id}-{run}-RESULT.json",
                   mime="application/json", key="dl.result", on_click="ignore", icon=":material/data_object:")
try:
    if typed.corrected:
        d2.download_button("Calibrated robot JSON", services.robot_json_bytes(res, robot, run),
                           file_name=f"{session.id}-{run}-robot.json", mime="application/json", key="dl.robot", on_click="ignore",
                           icon=":material/precision_manufacturing:")
    else:
        d2.download_button("Robot JSON (unchanged)", services.robot_json_bytes(res, robot, run),
                           file_name=f"{session.id}-{run}-robot-nominal.json", mime="application/json",
                           key="dl.robot", on_click="ignore", icon=":material/precision_manufacturing:",
                           help="The kinematics were kept at nominal: this file has the same DH as the robot you "
                                "started with.")
except (KeyError, ValueError) as exc:
    d2.error(f"robot JSON unavailable: {exc}")
if ds is not None:
    try:
        d3.download_button("Predictions CSV", services.predictions_csv_bytes(res, ds),
                           file_name=f"{session.id}-{run}-predictions.csv", mime="text/csv", key="dl.csv", on_click="ignore",
                           icon=":material/table:")
    except (DataFormatError, KeyError, ValueError, OSError) as exc:
        d3.error(f"CSV unavailable: {exc}")

key = ("report", run, str(session.results_dir / f"{run}.json"), typed.time_s, thr, s.operator)
cache = st.session_state.setdefault("results.html_cache", {})
if key not in cache:
    cache.clear()
    plan_for_report = st.session_state.get(("results.plan", run, typed.time_s))
    cache[key] = report.build_report(
        typed, run=run, session_id=session.id, operator=s.operator, threshold_mm=graded_threshold(typed, s.threshold_mm),
        why=advice.why_no_correction(typed, ds, robot, anchor_said=any("anchor moved" in r for r in o.reasons))
        if not typed.corrected and ds is not None else (),
        plan=plan_for_report if isinstance(plan_for_report, advice.NextMeasurement) else None,
        comparison=cost.sentence() if cost is not None else None).encode("utf-8")
d4.download_button("HTML report", cache[key], file_name=f"{session.id}-{run}-report.html", mime="text/html",
                   key="dl.html", on_click="ignore", icon=":material/description:")
ui.next_button("results", "Next: 7 · Archive")
