"""Step 5 · Calibrate: method (AMPC by default), comparison methods, live convergence with the run's phases, stop."""

from __future__ import annotations

import streamlit as st

import sessions as store
from app import figures, services, ui, worker
from app.state import KINEMATICS

c = ui.ctx()
if not ui.page_header("calibrate"):
    st.stop()
assert c.session is not None
session = c.session
s = c.state

KIN_LABELS = {
    "auto": "decide from the data (recommended)",
    "identifiable": "all parameters the data determine",
    "strong": "only the well-determined parameters",
}
KIN_HELP = ("Which DH parameters may be corrected. 'Decide from the data' keeps a correction only if it predicts "
            "held-out cable lengths better than the nominal robot (K-fold cross-validation on the training samples); "
            "otherwise the nominal kinematics are kept and only the set-up (anchor, planes) is calibrated.")

names = services.methods()
if s.method not in names:
    st.caption(f"Method {s.method.upper()} is not available here; using {names[0].upper()}.")
a, b = st.columns([2, 3])
with a:
    ui.bound(st.selectbox, "Method", "method", options=names, format_func=services.method_choice_label,
             value=services.resolve_method(s.method), help=services.METHOD_HELP)
s = ui.ctx().state
others = [m for m in names if m != s.method]
with b:
    ui.bound(st.multiselect, "Compare with", "compare", options=others, format_func=services.method_choice_label,
             value=tuple(m for m in s.compare if m in others),
             help="Other methods run on the same samples after the main one, for comparison.")
ui.bound(st.radio, "Kinematic parameters", "kinematics", options=list(KINEMATICS), format_func=lambda k: KIN_LABELS[k],
         horizontal=True, help=KIN_HELP)
with st.expander("Advanced"):
    x, y = st.columns(2)
    with x:
        ui.bound(st.slider, "Share of samples held out for the acceptance test", "test_fraction", min_value=0.05,
                 max_value=0.5, step=0.05)
    with y:
        ui.bound(st.number_input, "Random seed (test split, random search methods)", "seed", min_value=0,
                 max_value=10**6, step=1, cast=int)
s = ui.ctx().state
loaded = services.load_session_data(session, s)
assert loaded is not None
act = services.active_dataset(loaded, s.excluded)
sel_text = (f"{s.select_k} selected poses per plane (step 4), compared with a calibration on all samples"
            if s.select_enabled else "all samples")
st.caption(f"{len(act)} samples in use; fitted on {sel_text}. Acceptance: held-out cable RMSE ≤ {s.threshold_mm:g} mm.")

w = worker.get_worker(session)
running = w is not None and w.running
if not c.readonly and not running:
    services.prefetch_model_choice(act, s.robot_model(), s, session.id)  # while the operator chooses the method
b1, b2, _ = st.columns([2, 2, 4])
if b1.button("Run calibration", key="cal.start", type="primary", icon=":material/play_arrow:",
             disabled=running or c.readonly):
    try:
        selection = store.load_selection(session) if s.select_enabled else None
        w = worker.start_worker(session, act, s.robot_model(), services.run_specs(s), s.threshold_mm, selection)
        st.rerun()
    except ValueError as exc:
        st.error(str(exc))
if b2.button("Stop", key="cal.stop", icon=":material/stop:", disabled=not running,
             help="The solver stops at its next iteration; its best point so far is saved as the run's result."):
    assert w is not None
    w.stop()


def status_line(snap: worker.Snapshot) -> str:
    """What the job is doing, in words, with the iteration count of the final solve (as the result will count)."""
    if snap.state == "running":
        parts = [f"**Running** — {snap.phase} · {snap.elapsed_s:.1f} s"]
    else:
        word = {"done": "Finished", "stopped": "Stopped by the operator", "failed": "Failed"}[snap.state]
        parts = [f"**{word}** after {snap.elapsed_s:.1f} s"]
    for run, recs in snap.records.items():
        saved = snap.names.get(run)
        if saved is not None and saved in snap.iterations:
            ph = worker.final_phase(recs) or "solve"
            where = "in the final solve" if ph == "solve" else (
                f"in the final fit ({figures.PHASE_NAMES.get(ph, ph)}; the nominal kinematics were kept)")
            parts.append(f"{saved}: {snap.iterations[saved]} iterations {where} ({len(recs)} steps in all)")
        elif recs:
            ph = worker.final_phase(recs) or ""
            parts.append(f"{saved or run}: {worker.final_iterations(recs)} iterations of the "
                         f"{figures.PHASE_NAMES.get(ph, ph)} so far")
    return "  \n".join(parts)


@st.fragment(run_every=0.4 if running else None)
def live() -> None:
    cur = worker.get_worker(session)
    if cur is None:
        st.info("No calibration has run in this app session yet; the results of earlier runs are in step 6.")
        return
    snap = cur.snapshot()
    if snap.choice is not None:
        done, total, label = snap.choice
        if snap.choice_reused:
            st.caption(f"Model choice: reused — made earlier in this app session on the same data and settings "
                       f"(pose selection or an earlier run): {label}.")
        else:
            st.progress(min(done / max(total, 1), 1.0),
                        text=f"Model choice by cross-validation: {label} ({done} of {total})")
    elif snap.state == "running":
        st.progress(0.0, text="Model choice by cross-validation: starting")
    st.markdown(status_line(snap))
    # drawing the figure anew costs ~50 ms of the solver's GIL time per redraw: while its layout (runs, phase bands)
    # stays the same, the new iterations are put into the figure drawn before (~20x cheaper)
    shown = {snap.names.get(r, r): v for r, v in snap.records.items()}  # the names the runs are saved under
    layout = (id(cur), figures.convergence_layout(shown))
    cached = st.session_state.get("cal.fig")
    if cached is None or cached[0] != layout:
        cached = (layout, figures.convergence_figure(shown))
        st.session_state["cal.fig"] = cached
    else:
        figures.update_convergence_figure(cached[1], shown)
    st.plotly_chart(cached[1], key="cal.live", width="stretch")
    first = next((r for r, v in shown.items() if v), None)
    if first is not None:
        words = {"setup": "the set-up fit on the nominal kinematics (blue)",
                 "weights": "the noise model and robust weights (orange)",
                 "solve": "the final solve with the chosen method (green)"}
        seen = list(dict.fromkeys(ph for ph, _, _ in figures.phase_spans(shown[first])))
        shown = [words[ph] for ph in seen if ph in words]
        note = "" if "solve" in seen or running else (
            " No final solve of the kinematics: the model choice kept the nominal kinematics, so the set-up fit is the "
            "result (the same for every method).")
        st.caption(f"Shaded ({first}): " + ", ".join(shown) + "." + note + " A step is one iteration of any phase; "
                   "the misfit is re-weighted each time the noise model is re-estimated, so it can step up. The "
                   "iterations reported for a run are those of its final fit.")
    if snap.error:
        st.error(snap.error)
    if running and snap.state != "running":
        st.rerun()  # the page was drawn while running: redraw it whole (results, unlocked steps)


live()
if not running and w is not None:
    snap = w.snapshot()
    if snap.finished:
        choice = "reused from step 4" if snap.choice_reused else f"{snap.choice_s:.1f} s"
        parts = ", ".join(f"{k} {v:.1f} s" for k, v in snap.run_times.items())
        st.success(f"Calibration finished in {snap.elapsed_s:.1f} s: model choice {choice}, {parts}. "
                   "The results are in step 6.", icon=":material/check_circle:")
if c.progress.n_runs:
    st.dataframe(services.runs_table(session, s.threshold_mm), hide_index=True, width="stretch",
                 column_config={"run": st.column_config.TextColumn("run", pinned=True)})
ui.next_button("calibrate", "Next: 6 · Results")
