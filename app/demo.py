"""The demo session: its id and a cheap readiness check (no numerics imported), shared by the launcher, which
checks it before the app starts, and the archive service, which builds it."""

from __future__ import annotations

from pathlib import Path

DEMO_ID = "demo-simulated-rig"


def demo_ready(root: Path, demo_id: str) -> bool:
    """True when the demo session exists and is complete (cheap check: no numerics imported)."""
    import json

    try:
        m = json.loads((root / "sessions" / demo_id / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(m, dict) and m.get("status") not in (None, "new", "capturing")
