"""Step 4 · Select poses (MCS): observability index, k, DE or exchange; index-vs-k curve; selected poses on each
plane (in 3D on request); export of the poses to measure. Optional: planning from candidate poses before measuring."""

from __future__ import annotations

import json

import pandas as pd
import streamlit as st

import sessions as store
from app import figures, services, ui
from app.state import INDICES, SELECTORS

c = ui.ctx()
if not ui.page_header("select"):
    st.stop()
assert c.session is not None
session = c.session
s = c.state

INDEX_LABELS = {
    "O1": "O1 — largest information volume",
    "O2": "O2 — best-balanced directions (condition number)",
    "O3": "O3 — strongest weakest direction",
    "O4": "O4 — least noise amplification",
    "O5": "O5 — fewest weak directions",
    "O6": "O6 — balanced over all directions (recommended)",
}
INDEX_HELP = ("How good a set of poses is for calibration (observability index of the identification Jacobian's "
              "singular values σᵢ). O1 Borm–Menq: geometric mean (D-optimality); O2 Driels–Pathre: inverse condition "
              "number; O3 Nahvi: smallest σ; O4 Nahvi–Hollerbach: noise amplification σ_min²/σ_max; O5 "
              "Sun–Hollerbach: 1/Σ(1/σᵢ); O6 Wang et al. eq. (8): power mean (A-optimality, the paper's choice).")
SELECTOR_LABELS = {"exchange": "fast exchange search (recommended)", "de": "differential evolution (the paper's)"}
SELECTOR_HELP = "Greedy build then Fedorov exchange (seconds), or the paper's differential evolution (slower)."

loaded = services.load_session_data(session, s)
assert loaded is not None
act = services.active_dataset(loaded, s.excluded)
robot = s.robot_model()
if not c.readonly:
    services.prefetch_model_choice(act, robot, s, session.id)  # if step 3 has not: while the operator reads this

ui.bound(st.toggle, "Select a subset of the configurations (measurement configuration selection, MCS)",
         "select_enabled", also={"selection_done": False})
s = ui.ctx().state
if not s.select_enabled:
    try:
        n_train = str(len(services.training_positions(act, services.build_options(s, s.method, select=False))))
    except ValueError:  # too few samples for a split: step 5 says why
        n_train = "—"
    st.info(f"All {len(act)} samples are used; {n_train} of them for training (drawn per plane), the rest are held "
            "out to test the calibration.")
else:
    a, b, d = st.columns([3, 1, 3])
    with a:
        ui.bound(st.selectbox, "Observability index", "select_index", options=list(INDICES),
                 format_func=lambda k: INDEX_LABELS[k], also={"selection_done": False}, help=INDEX_HELP)
    with b:
        ui.bound(st.number_input, "k per plane", "select_k", min_value=1, max_value=2000, step=1, cast=int,
                 also={"selection_done": False})
    with d:
        ui.bound(st.radio, "Search", "selector", options=list(SELECTORS), format_func=lambda k: SELECTOR_LABELS[k],
                 also={"selection_done": False}, help=SELECTOR_HELP)
    s = ui.ctx().state
    st.caption("The selection is made on the training split for the model the calibration will use (with automatic "
               "choice: the one cross-validation picks), so these are exactly the poses it will be fitted on.")
    if st.button("Compute the selection", key="select.compute", type="primary", icon=":material/query_stats:",
                 disabled=c.readonly):
        bar = st.progress(0.0, text="Model choice by cross-validation: starting")

        def show(done: int, total: int, label: str) -> None:
            bar.progress(min(done / max(total, 1), 1.0), text=f"Model choice by cross-validation: {label} "
                         f"({done} of {total})" if not label.startswith("selecting") else label.capitalize() + " …")

        try:
            sel = services.compute_selection(act, robot, s, progress=show)
            services.save_selection(session, sel)
            st.session_state["select.time"] = sel["time_s"]
            st.rerun()
        except ValueError as exc:
            bar.empty()
            st.error(str(exc))
    sel = store.load_selection(session)
    if sel and s.selection_done:
        pos = services.selection_positions(sel, loaded, act)
        cols = st.columns(3)
        cols[0].metric(f"{sel['index']} of the selection", f"{sel['value']:.4g}", help=INDEX_HELP)
        cols[1].metric("poses selected", f"{len(pos)} ({sel['k_per_plane']} per plane)")
        cols[2].metric("from training samples", sel.get("n_train", "—"))
        anchor_words = {"shared": "one anchor for all planes", "per-plane": "one anchor per plane"}
        kin_words = {"nominal": "nominal kinematics (only the set-up is fitted)", "strong": "well-determined DH "
                     "parameters", "identifiable": "all DH parameters the data determine"}
        took = sel.get("time_s") or {}
        set_ = sel["settings"]
        anchor_txt = anchor_words.get(set_["anchor"], set_["anchor"])
        kin_txt = kin_words.get(set_["kinematics"], set_["kinematics"])
        skipped = (f" {len(sel['glitches_skipped'])} sample(s) that look like gross reading errors were not "
                   "candidates." if sel.get("glitches_skipped") else "")
        took_txt = ("" if "total" not in took else " Computed in under 0.1 s." if took["total"] < 0.05 else
                    f" Computed in {took['total']:.1f} s.")
        st.caption(f"Selected for the model the calibration will use: {anchor_txt}, {kin_txt}; "
                   f"{len(sel['parameters'])} parameters.{skipped}{took_txt}")
        st.plotly_chart(figures.index_curve_figure(sel["k"], sel["values"], sel["index"], sel["k_per_plane"]),
                        key="select.curve", width="stretch")
        st.plotly_chart(figures.plane_map_figure(act, robot, s.planes, selected=pos), key="select.map",
                        width="stretch")
        # the 3D view on request only: WebGL takes seconds to draw in a browser without a GPU (issue 13.8)
        if st.toggle("Show the selected poses in 3D", key="select.show3d"):
            st.plotly_chart(figures.tcp_figure(act, robot, s.planes, selected=pos), key="select.3d", width="stretch")
        table = pd.DataFrame({"plane": act.plane[pos], "line": act.line[pos],
                              **{f"q{i + 1} (deg)": act.q_deg[pos, i] for i in range(6)}})
        if act.sheet.astype(bool).any():
            table.insert(1, "sheet", act.sheet[pos])
        st.dataframe(table, hide_index=True, width="stretch", height=240,
                     column_config={"line": st.column_config.NumberColumn("line", help="the row as your spreadsheet "
                                                                          "or editor shows it (header counted)")})
        st.download_button("Download the poses to measure (POSES.csv)", services.poses_csv(act, pos),
                           file_name=f"{session.id}-poses.csv", mime="text/csv", key="select.poses", on_click="ignore",
                           icon=":material/download:")
    else:
        st.info("Compute the selection to see and export the chosen poses.")

with st.expander("Plan poses before measuring (candidate poses CSV: q1..q6[, plane])"):
    with st.form("plan"):
        cand = st.file_uploader("Candidate poses", type=["csv", "txt", "tsv"], key="plan.file")
        kk = st.number_input("k per plane", min_value=1, max_value=2000, value=int(s.select_k), key="plan.k")
        go = st.form_submit_button("Plan")
    if go:
        if cand is None:
            st.error("choose a CSV of candidate poses first")
        else:
            try:
                with st.spinner("Planning …"):
                    plan = services.plan_from_candidates(cand.getvalue(), cand.name, robot, int(kk), s.select_index,
                                                         s.selector, s.seed)
                st.session_state["plan.result"] = plan
            except ValueError as exc:
                st.error(str(exc))
    plan = st.session_state.get("plan.result")
    if plan:
        st.write(f"Measure {len(plan['selected_rows'])} of {plan['n_candidates']} candidates "
                 f"({plan['index']} = {plan['value']:.4g}); rows: " + ", ".join(map(str, plan["selected_rows"])))
        st.caption(plan.get("assumptions", ""))
        st.download_button("Download the plan (JSON)", json.dumps(plan, indent=2), file_name="plan.json",
                           mime="application/json", key="plan.download", on_click="ignore")

ui.next_button("select")
