"""What the wizard pages do, callable without streamlit, one module per wizard concern:

* :mod:`.session` — wizard sessions (create, state, choices) and the session's robot;
* :mod:`.data` — uploads (parsed as data only), the in-process data cache, sample and issue tables, plane check;
* :mod:`.setup` — calibration set-up: methods in words, options, the runs of a job;
* :mod:`.selection` — the measurement selection preview (the core's one selection path), saved with the session;
* :mod:`.results` — stored runs as typed results, tables, downloads, glitches with their lines, selection cost;
* :mod:`.archive` — the archive page and the demo session.

State of record is the session folder (``sessions.store``). Uploaded files are kept verbatim in
``<session>/upload/<name>``; captured samples live in ``samples.csv``. Parsed data sets are cached in-process by
file identity (path, size, mtime), so a page rerun never re-reads a large XLSX. Everything is re-exported here:
``from app import services; services.load_session_data(...)``.
"""

from __future__ import annotations

from ..state import PlaneSpec, WizardState  # noqa: F401  (the pages build states through services)
from .archive import (  # noqa: F401
    archive_rows,
    ensure_demo_session,
)
from .data import (  # noqa: F401
    DATA_EXT,
    FLATNESS_CONFLICT_MM,
    ISSUE_WORDS,
    MAX_UPLOAD_BYTES,
    NARROW_PATCH,
    SAMPLE_TABLE_COLUMNS,
    TILT_OFFER_DEG,
    UPLOAD_DIR,
    LoadedData,
    PlaneCheck,
    active_dataset,
    adopt_planes,
    flagged_keys,
    import_issue_table,
    import_upload,
    issue_summary,
    issue_text,
    load_session_data,
    parse_upload,
    plane_check,
    progress,
    row_flags,
    safe_filename,
    sample_keys,
    sample_table,
    tcp_points,
)
from .results import (  # noqa: F401
    SelectionCost,
    calibrated_robot,
    dh_frame,
    fit_glitches,
    glitch_table,
    import_issues,
    line_map,
    list_results,
    load_result,
    load_typed_results,
    metrics_table,
    min_samples_message,
    predictions_csv_bytes,
    remeasure_poses,
    result_json_bytes,
    robot_json_bytes,
    run_label,
    runs_table,
    selection_cost,
    table_frame,
    typed_result,
    with_lines,
)
from .selection import (  # noqa: F401
    compute_selection,
    plan_from_candidates,
    poses_csv,
    prefetch_model_choice,
    save_selection,
    selection_positions,
    training_positions,
)
from .session import (  # noqa: F401
    MAX_ROBOT_JSON_BYTES,
    ReadOnlyError,
    create_wizard_session,
    load_state,
    preset_robot,
    robot_from_json_bytes,
    robot_from_upload,
    robot_from_urdf_bytes,
    save_fields,
    session_choices,
)
from .setup import (  # noqa: F401
    METHOD_HELP,
    METHOD_WORDS,
    build_options,
    method_choice_label,
    method_label,
    methods,
    resolve_method,
    run_name,
    run_specs,
)
