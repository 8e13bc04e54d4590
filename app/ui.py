"""Streamlit glue shared by the step pages: the per-run context, widgets bound to the stored state, step gating.

Widgets never hold state of record. Each bound widget has a stable key; its value is seeded from the stored
state whenever that changes (another tab, a resumed session, a programmatic change) and every change is written
back at once through ``services.save_fields`` (a per-field read-modify-write under the session lock).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import streamlit as st

import sessions as store
from robocal.kinematics import DEFAULT_ROBOT

from . import services
from .state import STEP_TITLES, STEPS, Progress, StepStatus, WizardState, first_open_step, step_status

SID = "robocal.sid"
CTX = "robocal.ctx"
PAGES = "robocal.pages"
FLASH = "robocal.flash"
SEED = "robocal.seed."


@dataclass(frozen=True)
class Ctx:
    """What a page run needs: the open session (or None), its state and the step status."""

    session: store.Session | None
    state: WizardState
    progress: Progress
    status: dict[str, StepStatus]

    @property
    def readonly(self) -> bool:
        return self.state.status == "archived"


def flash(message: str, kind: str = "error") -> None:
    """A message shown at the top of the next page run (callbacks cannot draw)."""
    st.session_state.setdefault(FLASH, []).append((kind, message))


def _show_flash() -> None:
    for kind, msg in st.session_state.pop(FLASH, []):
        {"error": st.error, "warning": st.warning, "info": st.info, "success": st.success}.get(kind, st.info)(msg)


def bootstrap() -> Ctx:
    """Open the tab's session (session_state, else the ?session= query parameter) and compute the step status."""
    sid = st.session_state.get(SID)
    if sid is None:
        sid = st.query_params.get("session") or None
    session: store.Session | None = None
    state = WizardState()
    if sid:
        try:
            session = store.open_session(str(sid))
            state = services.load_state(session)
        except (FileNotFoundError, ValueError, OSError) as exc:
            flash(f"session {sid!r} cannot be opened: {exc}")
            session, sid = None, None
    st.session_state[SID] = sid
    if sid:
        if st.query_params.get("session") != sid:
            st.query_params["session"] = str(sid)
    elif "session" in st.query_params:
        del st.query_params["session"]
    prog = services.progress(session, state)
    ctx = Ctx(session, state, prog, step_status(state, prog))
    st.session_state[CTX] = ctx
    return ctx


def ctx() -> Ctx:
    c = st.session_state.get(CTX)
    return c if isinstance(c, Ctx) else bootstrap()


def refresh() -> Ctx:
    """Recompute the context after a change made during this run."""
    return bootstrap()


def open_session(sid: str | None) -> None:
    """Make ``sid`` the tab's session; widget seeds are dropped so the widgets show the new state."""
    st.session_state[SID] = sid
    for k in [k for k in st.session_state if str(k).startswith(SEED) or str(k).startswith("w.")]:
        del st.session_state[k]
    if sid:
        st.query_params["session"] = sid
    elif "session" in st.query_params:
        del st.query_params["session"]


# ------------------------------------------------------------------------------------------- bound widgets
def seed(key: str, value: Any) -> None:
    """Set the widget value from the stored state when the stored value changed (call before the widget)."""
    sk = SEED + key
    if key not in st.session_state or st.session_state.get(sk, object()) != value:
        st.session_state[key] = value
        st.session_state[sk] = value


def saver(field: str, key: str, cast: Callable[[Any], Any] | None = None, **also: Any) -> Callable[[], None]:
    """on_change callback: write the widget's value to the session (``also``: extra fields set with it)."""

    def cb() -> None:
        c = ctx()
        if c.session is None:
            return
        v = st.session_state[key]
        try:
            services.save_fields(c.session, **{field: cast(v) if cast else v}, **also)
        except (ValueError, OSError, TimeoutError) as exc:
            flash(str(exc))
            st.session_state[key] = getattr(c.state, field)

    return cb


def bound(widget: Callable[..., Any], label: str, field: str, *, key: str | None = None,
          cast: Callable[[Any], Any] | None = None, value: Any = None, also: dict[str, Any] | None = None,
          **kw: Any) -> Any:
    """``widget(label, key=...)`` showing and saving ``state.<field>`` (``value`` overrides the seed)."""
    c = ctx()
    k = key or f"w.{field}"
    v = getattr(c.state, field) if value is None else value
    seed(k, list(v) if isinstance(v, tuple) else v)
    kw.setdefault("disabled", c.readonly)
    return widget(label, key=k, on_change=saver(field, k, cast, **(also or {})), **kw)


# ---------------------------------------------------------------------------------------------- page frame
def icon(s: StepStatus) -> str:
    if not s.unlocked:
        return ":material/lock:"
    return ":material/check_circle:" if s.done else ":material/radio_button_unchecked:"


def page_for(step: str) -> Any:
    pages = st.session_state.get(PAGES) or {}
    return pages.get(step, f"steps/{step}.py")


def _qp() -> dict[str, str]:
    sid = st.session_state.get(SID)
    return {"session": str(sid)} if sid else {}


def page_header(step: str) -> bool:
    """Title, messages and the lock check; False when the step is locked (the page should stop)."""
    c = ctx()
    st.title(STEP_TITLES[step])
    _show_flash()
    s = c.status[step]
    if not s.unlocked:
        st.info(f"This step is locked: {s.reason}.", icon=":material/lock:")
        target = first_open_step(c.status)
        st.page_link(page_for(target), label=f"Go to {STEP_TITLES[target]}", icon=":material/arrow_forward:",
                     query_params=_qp())
        return False
    if c.readonly and step not in ("archive",):
        st.warning("This session is archived: it is read-only. Results and data can be viewed and downloaded.",
                   icon=":material/inventory_2:")
    return True


def next_button(step: str, label: str | None = None) -> None:
    """"Next" link to the following step, enabled once this step is done (a link: the current page is not
    rerun, so leaving a heavy page costs nothing)."""
    c = ctx()
    i = STEPS.index(step)
    if i + 1 >= len(STEPS):
        return
    nxt = STEPS[i + 1]
    done = c.status[step].done
    st.page_link(page_for(nxt), label=label or f"Next: {STEP_TITLES[nxt]}", icon=":material/arrow_forward:",
                 disabled=not done, query_params=_qp())
    if not done:
        st.caption("Complete this step to continue.")


def sidebar(c: Ctx) -> None:
    with st.sidebar:
        if c.session is None:
            st.caption("No session open: start one in step 1.")
            return
        s = c.state
        robot = s.robot.get("name") if isinstance(s.robot, dict) else DEFAULT_ROBOT
        st.markdown(f"**Session** `{c.session.id}`  \n{s.operator or '—'} · {robot} · *{s.status}*")
        st.caption(f"{c.progress.n_valid} valid samples · {c.progress.n_runs} calibration run(s)")


def options_index(options: Sequence[Any], value: Any) -> int:
    try:
        return list(options).index(value)
    except ValueError:
        return 0
