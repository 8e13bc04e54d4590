"""Step 2 · Planes: number, labels, nominal orientation; sensor noise; acceptance threshold; anchor."""

from __future__ import annotations

from dataclasses import replace

import pandas as pd
import streamlit as st

from app import services, ui
from app.state import ANCHORS, MAX_PLANES, PlaneSpec, planes_problems, settings_problems

c = ui.ctx()
if not ui.page_header("planes"):
    st.stop()
assert c.session is not None
s = c.state

ANCHOR_LABELS = {
    "per-plane": "moved between planes (one anchor per plane)",
    "shared": "fixed for all planes (one shared anchor)",
    "auto": "decide from the data (cross-validation, recommended)",
}

st.markdown("The reference planes the dial indicator touches, the sensors' noise and what counts as a pass.")
ui.seed("planes.n", len(s.planes))
n = int(st.number_input("Number of planes", min_value=1, max_value=MAX_PLANES, step=1, key="planes.n",
                        disabled=c.readonly))
with st.form("planes_form"):
    specs = []
    for i in range(n):
        cur = s.planes[i] if i < len(s.planes) else PlaneSpec(f"P{i + 1}", 0.0)
        a, b = st.columns([2, 2])
        ui.seed(f"planes.label.{i}", cur.label)
        ui.seed(f"planes.tilt.{i}", float(cur.tilt_deg))
        with a:
            lab = st.text_input(f"Plane {i + 1} label", key=f"planes.label.{i}", max_chars=40)
        with b:
            tilt = st.number_input(f"Plane {i + 1} nominal tilt to the ground (deg)", min_value=0.0, max_value=180.0,
                                   step=5.0, key=f"planes.tilt.{i}",
                                   help="0 = parallel to the ground, 90 = perpendicular. A starting value for the "
                                        "drawings and the plane check only: the calibration fits each plane's "
                                        "orientation from the data.")
        specs.append(PlaneSpec(lab.strip(), float(tilt)))
    st.subheader("Sensors and acceptance")
    a, b, d = st.columns(3)
    ui.seed("planes.sigma_L", float(s.sigma_L_mm))
    ui.seed("planes.sigma_D", float(s.sigma_D_mm))
    ui.seed("planes.threshold", float(s.threshold_mm))
    ui.seed("planes.anchor", s.anchor)
    with a:
        sig_l = st.number_input("Cable sensor noise, 1σ (mm)", min_value=0.001, max_value=10.0, step=0.01,
                                format="%.3f", key="planes.sigma_L",
                                help="The drawstring sensor's repeatability from its data sheet (σ_L). The "
                                     "calibration estimates the real noise and never goes below this value.")
    with b:
        sig_d = st.number_input("Dial indicator noise, 1σ (mm)", min_value=0.001, max_value=10.0, step=0.005,
                                format="%.3f", key="planes.sigma_D",
                                help="The dial indicator's repeatability (σ_D); a floor for the estimated noise.")
    with d:
        thr = st.number_input("Pass when the held-out error is at most (mm)", min_value=0.001, max_value=100.0,
                              step=0.05, format="%.3f", key="planes.threshold",
                              help="Acceptance test: RMS of the cable-length error on the held-out samples (not "
                                   "used by the fit). Each run keeps the threshold it was graded against.")
    anchor = st.radio("Drawstring sensor anchor", list(ANCHORS), format_func=lambda k: ANCHOR_LABELS[k],
                      key="planes.anchor", horizontal=True)
    ok = st.form_submit_button("Confirm planes and settings", type="primary", icon=":material/check:",
                               disabled=c.readonly)

if ok:
    new = replace(s, planes=tuple(specs), sigma_L_mm=float(sig_l), sigma_D_mm=float(sig_d), threshold_mm=float(thr),
                  anchor=str(anchor))
    problems = planes_problems(new.planes) + settings_problems(new)
    if problems:
        for p in problems:
            st.error(p)
    else:
        try:
            services.save_fields(c.session, planes=new.planes, sigma_L_mm=new.sigma_L_mm, sigma_D_mm=new.sigma_D_mm,
                                 threshold_mm=new.threshold_mm, anchor=new.anchor, planes_confirmed=True)
            ui.flash("Planes and settings saved.", "success")
            st.rerun()
        except ValueError as exc:
            st.error(str(exc))

st.subheader("Nominal planes")
st.dataframe(pd.DataFrame([{"plane": p.label, "tilt (deg)": p.tilt_deg, "nominal normal (base frame)":
                            ", ".join(f"{v + 0.0:+.3f}".replace("-0.000", "+0.000") for v in p.normal())}
                           for p in s.planes]),
             hide_index=True, width="stretch")
if s.planes_confirmed:
    st.success(f"{len(s.planes)} plane(s) confirmed; a run passes when its held-out error is at most "
               f"{s.threshold_mm:.3f} mm.",
               icon=":material/check_circle:")
else:
    st.info("Confirm the planes and settings to unlock the capture step.")
ui.next_button("planes")
