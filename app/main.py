"""robocal calibration wizard: ``streamlit run app/main.py`` (or ``python -m app.launch``, ``make run``).

One page per step (st.navigation); the state of record is the session folder under ROBOCAL_DATA.
"""

from __future__ import annotations

import streamlit as st

from app import ui
from app.state import STEP_TITLES, STEPS

st.set_page_config(page_title="robocal · calibration wizard", page_icon=":material/precision_manufacturing:",
                   layout="wide")
ctx = ui.bootstrap()
pages = {
    s: st.Page(f"steps/{s}.py", title=STEP_TITLES[s], icon=ui.icon(ctx.status[s]), url_path=s, default=(s == "session"))
    for s in STEPS
}
st.session_state[ui.PAGES] = pages
ui.sidebar(ctx)
st.navigation(list(pages.values())).run()
