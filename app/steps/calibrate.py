"""Step 5 · Calibrate: method (AMPC by default), comparison methods, live convergence, stop button."""

from __future__ import annotations

import collections
import time

import streamlit as st

from app import figures, model_cache, services, ui, worker
from app.state import KINEMATICS

c = ui.ctx()
if not ui.page_header("calibrate"):
    st.stop()
assert c.session is not None
session = c.session
s = c.state

KIN_LABELS = {
    "auto": "decide by cross-validation (recommended: a correction must predict held-out data better)",
    "identifiable": "all identifiable DH parameters",
    "strong": "strongly identifiable subset only",
}

names = services.methods()
if s.method not in names:
    st.caption(f"Method {s.method.upper()} is not available here; using {names[0].upper()}.")
a, b = st.columns([2, 3])
with a:
    ui.bound(st.selectbox, "Method", "method", options=names, format_func=services.method_label,
             value=services.resolve_method(s.method))
s = ui.ctx().state
others = [m for m in names if m != s.method]
with b:
    ui.bound(st.multiselect, "Compare with", "compare", options=others, format_func=services.method_label,
             value=tuple(m for m in s.compare if m in others))
ui.bound(st.radio, "Kinematic parameters", "kinematics", options=list(KINEMATICS), format_func=lambda k: KIN_LABELS[k],
         horizontal=True)
with st.expander("Advanced"):
    x, y = st.columns(2)
    with x:
        ui.bound(st.slider, "Held-out test fraction", "test_fraction", min_value=0.05, max_value=0.5, step=0.05)
    with y:
        ui.bound(st.number_input, "Random seed (split, stochastic solvers)", "seed", min_value=0, max_value=10**6,
                 step=1, cast=int)
s = ui.ctx().state
loaded = services.load_session_data(session, s)
assert loaded is not None
act = services.active_dataset(loaded, s.excluded)
if not c.readonly:  # start the (deterministic, slow with automatic choices) model choice while the operator reads
    model_cache.prefetch(act, s.robot_model(), services.build_options(s, services.resolve_method(s.method)))
sel_text = f"MCS on ({s.select_index}, k = {s.select_k} per plane, {s.selector})" if s.select_enabled else "all samples"
st.caption(f"{len(act)} samples, {sel_text}; anchors: {s.anchor}; σ_L {s.sigma_L_mm:g} mm, σ_D {s.sigma_D_mm:g} mm; "
           f"acceptance: test RMSE ≤ {s.threshold_mm:g} mm.")

w = worker.get_worker(session)
running = w is not None and w.running
b1, b2, _ = st.columns([2, 2, 4])
if b1.button("Run calibration", key="cal.start", type="primary", icon=":material/play_arrow:",
             disabled=running or c.readonly):
    chosen = services.resolve_method(s.method)
    todo = [chosen, *[m for m in s.compare if m != chosen and m in names]]
    specs = [worker.RunSpec(services.run_name(m, s), services.build_options(s, m)) for m in todo]
    try:
        w = worker.start_worker(session, act, s.robot_model(), specs)
        st.session_state["cal.clicked"] = w.t_start
        st.rerun()
    except ValueError as exc:
        st.error(str(exc))
if b2.button("Stop", key="cal.stop", icon=":material/stop:", disabled=not running):
    assert w is not None
    w.stop()


@st.fragment(run_every=0.4 if running else None)
def live() -> None:
    cur = worker.get_worker(session)
    if cur is None:
        st.info("No calibration has run in this app process yet; results of earlier runs are in step 6.")
        return
    snap = cur.snapshot()
    n_it = {k: len(v) for k, v in snap.records.items()}
    st.markdown(f"**{snap.state}** — {snap.phase}; {snap.elapsed_s:.1f} s; iterations "
                + ", ".join(f"{k}: {max(v - 1, 0)}" for k, v in n_it.items()))
    if st.session_state.get("cal.times.job") != cur.job:
        st.session_state["cal.times.job"] = cur.job
        st.session_state["cal.times"] = collections.deque(maxlen=12)
    times = st.session_state["cal.times"]
    times.append(time.monotonic())
    n = st.session_state["cal.refresh"] = st.session_state.get("cal.refresh", 0) + 1
    rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 and running else None
    st.caption(f"live update #{n} · " + (f"{rate:.1f} updates/s" if rate else "idle" if not running else "starting"))
    st.plotly_chart(figures.convergence_figure(snap.records), key="cal.live", width="stretch")
    if snap.error:
        st.error(snap.error)
    if running and snap.state != "running":
        st.rerun()  # the page was drawn while running: redraw it whole (results, unlocked steps)


live()
if not running and w is not None:
    snap = w.snapshot()
    if snap.finished:
        parts = ", ".join(f"{k} {v:.2f} s" for k, v in snap.run_times.items())
        st.success(f"Finished {', '.join(snap.finished)} in {snap.elapsed_s:.2f} s after the click (job {w.job}): "
                   f"model choice {snap.choice_s:.2f} s, {parts}.",
                   icon=":material/check_circle:")
if c.progress.n_runs:
    st.dataframe(services.runs_table(session, s.threshold_mm), hide_index=True, width="stretch")
ui.next_button("calibrate", "Next: 6 · Results")
