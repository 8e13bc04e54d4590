"""robocal.io reliability (issue 14 items 5, 6, 9, 13, 15; issue 13 item 5): bounded screening, bounded shapes,
line numbers as the user sees them, candidate files through the same reader, structured warnings, atomic writes."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import openpyxl
import pytest

from robocal.data import Dataset
from robocal.io import (
    MAX_COLUMNS,
    DataFormatError,
    DataWarning,
    data_warnings,
    load_candidates,
    load_candidates_bytes,
    load_dataset,
    load_dataset_bytes,
    write_csv,
    write_text_atomic,
)
from robocal.io.screening import size_factor
from robocal.sim import make_rig

HEADER = "q1,q2,q3,q4,q5,q6,L,D,plane"
Q_HEADER = "q1,q2,q3,q4,q5,q6,plane"


def smooth_lines(n: int, plane: str = "P1", seed: int = 0, cycles: float = 2.0) -> list[str]:
    """A smooth recording (slow joint sweeps, 3-decimal readings) as CSV lines without header."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, cycles * 2 * np.pi, n)
    q = np.stack([3 * np.sin(t), -48 + 2 * np.sin(0.7 * t), 172 - 3 * np.sin(0.7 * t), -358.2 + 0.05 * np.sin(0.3 * t),
                  53 + 1.5 * np.cos(0.7 * t), 21 + 3 * np.sin(t)], axis=1) + rng.normal(0.0, 0.002, (n, 6))
    L = 300.0 + 60.0 * np.sin(t) + rng.normal(0, 0.01, n)
    D = 6.0 + 2.0 * np.cos(0.5 * t) + rng.normal(0, 0.002, n)
    return [",".join([*(f"{v:.3f}" for v in q[i]), f"{L[i]:.2f}", f"{D[i]:.3f}", plane]) for i in range(n)]


# ------------------------------------------------------------------------------------------------ item 6: screening


def test_size_factor_is_one_up_to_the_reference_and_grows_slowly() -> None:
    assert size_factor(10, 1000) == 1.0 and size_factor(1000, 1000) == 1.0
    assert 1.2 < size_factor(33_334, 1000) < 1.3
    assert size_factor(10**6, 1000) < 1.5


@pytest.fixture(scope="module")
def clean_sim_100k(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """100k clean rows of the simulated rig: its poses (IK on random targets, genuine q5 wrap-arounds) and its
    noisy readings, resampled with sensor-size jitter (simulating 100k poses directly takes ~1 min)."""
    rig = make_rig(seed=5, clean=True)  # no glitches: the screening's false-flag rate is the question
    pool, glitch = rig.dataset(1500, seed=1)
    assert not glitch.any()
    rng = np.random.default_rng(0)
    parts = []
    for pl in pool.planes:
        idx = rng.choice(np.flatnonzero(pool.plane == pl), 33_334)
        parts.append(Dataset.from_arrays(pool.q_deg[idx] + rng.normal(0, 0.01, (idx.size, 6)),
                                         pool.L_mm[idx] + rng.normal(0, 0.02, idx.size),
                                         pool.D_mm[idx] + rng.normal(0, 0.005, idx.size), pool.plane[idx]))
    ds = Dataset.from_arrays(np.concatenate([p.q_deg for p in parts]), np.concatenate([p.L_mm for p in parts]),
                             np.concatenate([p.D_mm for p in parts]), np.concatenate([p.plane for p in parts]))
    path = tmp_path_factory.mktemp("sim100k") / "sim100k.csv"
    write_csv(ds, path)
    return path


def test_clean_100k_simulated_rows_are_not_flagged(clean_sim_100k: Path) -> None:
    """Issue 14 item 6: the fixed thresholds flagged 626 of these rows (q5 glitches: an unordered pose set)."""
    ds = load_dataset(clean_sim_100k)
    assert len(ds) == 100_002
    flagged = [i for i in ds.issues if i.kind in ("glitch", "outlier")]
    assert len(flagged) <= 10, flagged[:3]  # at most 1 in 10k clean rows


def test_clean_100k_smooth_recording_is_not_flagged_but_its_glitches_are(tmp_path: Path) -> None:
    lines = []
    for j, pl in enumerate(("A", "B", "C")):
        lines += smooth_lines(33_334, pl, seed=j, cycles=200)
    bad = lines[50_000].split(",")
    bad[3] = bad[3].replace("-358.", "-359.")  # a typed wrong digit in the wrist angle, data row 50001
    lines[50_000] = ",".join(bad)
    p = tmp_path / "long.csv"
    p.write_text("\n".join([HEADER, *lines]) + "\n")
    ds = load_dataset(p)
    assert [(i.row, i.column) for i in ds.issues] == [(50_001, "q4")]
    assert ds.issues[0].kind in ("glitch", "outlier") and "likely a data-entry error" in ds.issues[0].message


def test_unordered_pose_set_is_screened_by_value_only(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    q = rng.uniform(-60, 60, (300, 6))
    q[rng.random(300) < 0.05, 4] += 240.0  # a genuine second cluster (wrist flipped), 5 % of the poses
    L = rng.uniform(200, 800, 300)
    L[17] = 8000.0  # an extra zero typed into L: far from every other value
    rows = [",".join([*(f"{v:.3f}" for v in q[i]), f"{L[i]:.2f}", "1.000", "P1"]) for i in range(300)]
    p = tmp_path / "poses.csv"
    p.write_text("\n".join([HEADER, *rows]) + "\n")
    ds = load_dataset(p)
    assert [(i.row, i.column, i.kind) for i in ds.issues] == [(18, "L", "outlier")]


# ------------------------------------------------------------------------------------------------ item 9: shapes


def test_too_many_columns_refused_on_the_header_line() -> None:
    header = HEADER + "".join(f",x{j}" for j in range(MAX_COLUMNS))
    data = (header + "\n" + "\n".join(line + "," * MAX_COLUMNS for line in smooth_lines(5)) + "\n").encode()
    with pytest.raises(DataFormatError, match=rf"^wide\.csv: {MAX_COLUMNS + 9} columns in the header line; "
                                              rf"at most {MAX_COLUMNS} are supported"):
        load_dataset_bytes(data, "wide.csv")
    huge = ",".join(f"c{j}" for j in range(100_000)).encode() + b"\n1,2\n"
    with pytest.raises(DataFormatError, match=r"^huge\.csv: 100000 columns in the header line"):
        load_dataset_bytes(huge, "huge.csv")


def test_missing_columns_refused_before_the_body_is_parsed() -> None:
    # the body is ragged and not numeric: the header alone decides
    data = b"q1,q2,q3,q4,q5,q6,L,plane\n" + b"x,y\n" * 1000
    with pytest.raises(DataFormatError, match=r"^m\.csv: missing columns: D \(found: q1, .*, L, plane\)$"):
        load_dataset_bytes(data, "m.csv")


def test_wide_xlsx_sheet_refused(tmp_path: Path) -> None:
    wb = openpyxl.Workbook()
    ws = wb.active
    assert ws is not None
    ws.title = "P1"
    ws.append(HEADER.split(","))
    ws.cell(row=2, column=MAX_COLUMNS + 20, value=1.0)
    p = tmp_path / "wide.xlsx"
    wb.save(p)
    with pytest.raises(DataFormatError, match=rf"^wide\.xlsx: sheet 'P1' is {MAX_COLUMNS + 20} columns wide; at most"):
        load_dataset(p)


def test_no_valid_rows_names_the_first_problem_without_counting_the_rest() -> None:
    data = (HEADER + "\n" + "\n".join("x,2,3,4,5,6,300,1,P1" for _ in range(5000)) + "\n").encode()
    with pytest.raises(DataFormatError) as info:
        load_dataset_bytes(data, "x.csv")
    assert str(info.value) == ("x.csv: no valid rows (5000 data rows; first problem: line 2 (data row 1), column q1: "
                               "not a number ('x'))")


# ------------------------------------------------------------------------------------------------ lines (issue 13.5)


def test_csv_lines_count_the_header_leading_blank_lines_and_quoted_newlines(tmp_path: Path) -> None:
    body = smooth_lines(12)
    body[3] = body[3] + ',"two\nlines"'
    body = [b if i == 3 else b + ",plain" for i, b in enumerate(body)]
    body[7] = body[7].replace(",P1,", ",,")  # data row 8: empty plane label
    p = tmp_path / "l.csv"
    p.write_text("\n\n" + HEADER + ",note\n" + "\n".join(body) + "\n")
    ds = load_dataset(p)
    # header on line 3; data row 4 spans lines 7-8, so data row 5 is on line 9
    assert ds.row[:6].tolist() == [1, 2, 3, 4, 5, 6]
    assert ds.line[:6].tolist() == [4, 5, 6, 7, 9, 10]
    (issue,) = ds.issues
    assert (issue.row, issue.line) == (8, 12)
    assert issue.message == "line 12 (data row 8), column plane: empty plane label"
    assert issue.to_dict()["line"] == 12 and issue.to_dict()["row"] == 8


def test_xlsx_lines_are_excel_rows(tmp_path: Path) -> None:
    wb = openpyxl.Workbook()
    ws = wb.active
    assert ws is not None
    ws.title = "HSR-P1"
    ws.append([])
    ws.append(["recorded 2024-05-01"])  # a title row above the header: not a q1..q6 header, skipped as text?
    ws.append(HEADER.split(",")[:8])
    for line in smooth_lines(12):
        ws.append([float(v) for v in line.split(",")[:8]])
    ws.cell(row=9, column=3, value="bad")  # Excel row 9 = data row 6
    p = tmp_path / "x.xlsx"
    wb.save(p)
    with pytest.raises(DataFormatError):
        load_dataset(p)  # the first non-blank row is the header: a title row above it is not supported
    ws.delete_rows(2)
    wb.save(p)
    ds = load_dataset(p)
    assert ds.line[:3].tolist() == [3, 4, 5]  # header in Excel row 2
    (issue,) = ds.issues
    assert (issue.sheet, issue.row, issue.line) == ("HSR-P1", 6, 8)
    assert issue.message == "sheet 'HSR-P1' line 8 (data row 6), column q3: not a number ('bad')"


@pytest.mark.hsrp
def test_hsrp_lines_are_the_workbook_rows(hsrp_path: Path) -> None:
    ds = load_dataset(hsrp_path)
    issues = {(i.sheet, i.row): i for i in ds.issues}
    q4 = issues[("HSR-P1", 125)]
    assert q4.line == 126 and q4.message.startswith("sheet 'HSR-P1' line 126 (data row 125), column ")
    np.testing.assert_array_equal(ds.line, ds.row + 1)


def test_dataset_line_defaults_and_follows_subsets() -> None:
    ds = Dataset.from_arrays(np.zeros((4, 6)), np.ones(4), np.zeros(4), ["a"] * 4)
    assert ds.line.tolist() == [2, 3, 4, 5]
    assert ds.subset([3, 1]).line.tolist() == [5, 3]
    positional = Dataset(ds.q_deg, ds.L_mm, ds.D_mm, ds.plane, ds.order, ds.row + 10, ds.sheet)
    assert positional.line.tolist() == [12, 13, 14, 15]
    with pytest.raises(ValueError, match=r"line: expected shape \(4,\)"):
        Dataset(ds.q_deg, ds.L_mm, ds.D_mm, ds.plane, ds.order, ds.row, ds.sheet, line=np.zeros(3, dtype=np.int64))


# ------------------------------------------------------------------------------------------------ encodings (item 15)


@pytest.mark.parametrize("codec", ["utf-16-le", "utf-16-be"])
def test_utf16_without_bom_is_read(codec: str) -> None:
    text = "\n".join([HEADER, *smooth_lines(10)]) + "\n"
    ds = load_dataset_bytes(text.encode(codec), "u.csv")
    assert len(ds) == 10 and ds.issues == ()


def test_binary_with_nul_bytes_still_refused() -> None:
    with pytest.raises(DataFormatError, match=r"^b\.csv: binary data \(NUL bytes\)"):
        load_dataset_bytes(bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8)), "b.csv")


# ------------------------------------------------------------------------------------------------ item 5: warnings


def test_data_warnings_report_units_excluded_rows_and_suspects(tmp_path: Path) -> None:
    lines = smooth_lines(40)
    rad = []
    for i, line in enumerate(lines):
        c = line.split(",")
        c[:6] = [f"{np.deg2rad(float(v)) % (2 * np.pi) - np.pi:.5f}" for v in c[:6]]
        if i == 4:
            c[6] = "abc"
        rad.append(",".join(c))
    p = tmp_path / "rad.csv"
    p.write_text("\n".join([HEADER, *rad]) + "\n")
    ws = data_warnings(load_dataset(p))
    assert [w.kind for w in ws] == ["unit", "excluded"]
    assert "look like radians" in ws[0].message and ws[0].column == "q1..q6"
    assert ws[1] == DataWarning("excluded", "1 row excluded as invalid (first: line 6 (data row 5), column L: "
                                            "not a number ('abc'))", count=1)
    assert all("\n" not in w.message for w in ws) and ws[1].to_dict()["count"] == 1
    clean = tmp_path / "ok.csv"
    clean.write_text("\n".join([HEADER, *lines]) + "\n")
    assert data_warnings(load_dataset(clean)) == ()
    dup = tmp_path / "dup.csv"
    dup.write_text("\n".join([HEADER, *lines, lines[2]]) + "\n")
    (w,) = data_warnings(load_dataset(dup))
    assert w.kind == "suspect" and w.count == 1 and "kept in the data" in w.message and "line 42" in w.message


# ------------------------------------------------------------------------------------------------ item 13: candidates


def cand_text(n: int = 12) -> list[str]:
    return [",".join(line.split(",")[:6] + ["P1" if i % 2 else "P2"]) for i, line in enumerate(smooth_lines(n))]


def test_candidates_need_only_q_and_keep_rows() -> None:
    ds = load_candidates_bytes(("\n".join([Q_HEADER, *cand_text()]) + "\n").encode(), "c.csv")
    assert len(ds) == 12 and ds.planes == ("P2", "P1") and ds.issues == ()
    assert np.all(ds.L_mm == 0) and np.all(ds.D_mm == 0) and ds.row.tolist() == list(range(1, 13))
    no_plane = load_candidates_bytes(b"q1,q2,q3,q4,q5,q6\n1,2,3,4,5,6\n", "n.csv")
    assert no_plane.planes == ("P1",)
    with_ld = load_candidates_bytes(b"q1,q2,q3,q4,q5,q6,L,D\n1,2,3,4,5,6,,x\n", "ld.csv")
    assert len(with_ld) == 1 and with_ld.issues == () and with_ld.extra == {}


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"", "e.csv: file is empty"),
        (b"q1,q1,q2,q3,q4,q5,q6\n1,1,2,3,4,5,6\n", "e.csv: duplicate column 'q1' (columns 1 and 2)"),
        (b"q1,q2,q3,q4,q5\n1,2,3,4,5\n", "e.csv: missing columns: q6 (found: q1, q2, q3, q4, q5)"),
        (b"q1,q2,q3,q4,q5,q6\ninf,2,3,4,5,6\n",
         "e.csv: no valid rows (1 data row; first problem: line 2 (data row 1), column q1: not a finite number ('inf'))"),
    ],
)
def test_candidate_files_refused_with_one_line(content: bytes, expected: str) -> None:
    with pytest.raises(DataFormatError) as info:
        load_candidates_bytes(content, "e.csv")
    assert str(info.value) == expected


def test_candidate_cells_validated_like_measurements() -> None:
    rows = cand_text()
    rows[2] = rows[2].replace(rows[2].split(",")[0], "inf", 1)  # data row 3
    c = rows[5].split(",")
    c[1] = "1e308"  # data row 6
    rows[5] = ",".join(c)
    rows[8] = ",".join(rows[8].split(",")[:6] + [""])  # data row 9: empty plane label
    ds = load_candidates_bytes(("\ufeff" + "\n".join([Q_HEADER, *rows]) + "\n").encode(), "c.csv")  # UTF-8 BOM
    got = [(i.row, i.column, i.kind) for i in ds.issues]
    assert got == [(3, "q1", "invalid"), (6, "q2", "out_of_range"), (9, "plane", "invalid")]
    assert "1e308 is out of range (|q| <= 720 deg)" in ds.issues[1].message
    assert len(ds) == 9 and not {3, 6, 9} & set(ds.row.tolist())


def test_candidates_utf16_and_xlsx(tmp_path: Path) -> None:
    text = "\n".join([Q_HEADER, *cand_text()]) + "\n"
    assert len(load_candidates_bytes(text.encode("utf-16"), "c.txt")) == 12
    wb = openpyxl.Workbook()
    ws = wb.active
    assert ws is not None
    ws.title = "poses"
    ws.append(Q_HEADER.split(","))
    for line in cand_text():
        c = line.split(",")
        ws.append([*(float(v) for v in c[:6]), c[6]])
    p = tmp_path / "c.xlsx"
    wb.save(p)
    ds = load_candidates(p)
    assert len(ds) == 12 and ds.planes == ("P2", "P1") and ds.line.tolist() == list(range(2, 14))


def test_planning_read_candidates_is_the_io_reader(tmp_path: Path) -> None:
    from robocal.planning import read_candidates

    p = tmp_path / "c.csv"
    p.write_bytes(b"")
    with pytest.raises(DataFormatError, match=r"^c\.csv: file is empty$"):
        read_candidates(p)


# ------------------------------------------------------------------------------------------------ atomic writes


def test_write_text_atomic_replaces_keeps_mode_and_leaves_nothing_on_failure(tmp_path: Path,
                                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    p = tmp_path / "out.json"
    p.write_text("old\n")
    os.chmod(p, 0o640)
    write_text_atomic(p, "new\n")
    assert p.read_text() == "new\n" and stat.S_IMODE(p.stat().st_mode) == 0o640
    link = tmp_path / "link.json"
    link.symlink_to(p)
    write_text_atomic(link, "via link\n")
    assert link.is_symlink() and p.read_text() == "via link\n"

    def broken(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError, match="No space left"):
        write_text_atomic(p, "never\n")
    assert p.read_text() == "via link\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["link.json", "out.json"]


def test_columns_csv_writes_what_pandas_wrote() -> None:
    """PRED.csv without pandas (issue 21.9): the same bytes as the ``DataFrame.to_csv(index=False)`` it replaces."""
    pd = pytest.importorskip("pandas")
    from robocal.io import columns_csv

    rng = np.random.default_rng(3)
    n = 400
    x = rng.normal(0.0, 1.0, n) * 10.0 ** rng.integers(-20, 20, n)
    x[:8] = [np.nan, -0.0, 0.0, 1e16, 1e-5, 123456789012.0, np.inf, -np.inf]
    cols = {"row": np.arange(1, n + 1, dtype=np.int64), "line": np.arange(2, n + 2, dtype=np.int64),
            "sheet": np.asarray(["P1", 'a,"b"', "x y", "", "ü\n2"] * (n // 5)), "q1": x, "L": np.round(x, 3),
            "plane": np.asarray(["P1", "P2"] * (n // 2))}
    assert columns_csv(cols) == pd.DataFrame(cols).to_csv(index=False)
    empty = {k: v[:0] for k, v in cols.items()}
    assert columns_csv(empty) == pd.DataFrame(empty).to_csv(index=False)
