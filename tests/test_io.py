"""Tests for robocal.io: CSV/XLSX import, validation messages, screening, round-trip, limits."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import openpyxl
import pytest

from robocal.data import DataIssue, Dataset
from robocal.io import DataFormatError, Ranges, Screening, load_dataset, load_dataset_bytes, write_csv

HEADER = ["q1", "q2", "q3", "q4", "q5", "q6", "L", "D", "plane"]


def smooth_rows(n: int = 60, plane: str = "P1", seed: int = 0) -> list[list[str]]:
    """A smooth recording (like HSR-P: slow joint sweeps, 3-decimal readings) as text cells."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 4.0 * np.pi, n)
    q = np.stack(
        [
            3.0 * np.sin(t),
            -48.0 + 2.0 * np.sin(0.7 * t),
            172.0 - 3.0 * np.sin(0.7 * t),
            -358.2 + 0.05 * np.sin(0.3 * t),
            53.0 + 1.5 * np.cos(0.7 * t),
            21.0 + 3.0 * np.sin(t),
        ],
        axis=1,
    )
    q += rng.normal(0.0, 0.002, q.shape)
    L = 300.0 + 60.0 * np.sin(t)
    D = 6.0 + 2.0 * np.cos(0.5 * t)
    return [[f"{v:.3f}" for v in q[i]] + [f"{L[i]:.2f}", f"{D[i]:.3f}", plane] for i in range(n)]


def write_text(path: Path, header: list[str], rows: list[list[str]], sep: str = ",") -> Path:
    path.write_text("\n".join(sep.join(r) for r in [header, *rows]) + "\n", encoding="utf-8")
    return path


def by_kind(ds: Dataset, kind: str) -> list[DataIssue]:
    return [i for i in ds.issues if i.kind == kind]


# ------------------------------------------------------------------------------------------------ good files


def test_good_csv_loads_values_rows_and_order(tmp_path: Path) -> None:
    rows = smooth_rows(12)
    p = write_text(tmp_path / "samples.csv", HEADER, rows)
    ds = load_dataset(p)
    assert len(ds) == 12
    assert ds.issues == ()
    assert ds.source == "samples.csv"
    np.testing.assert_array_equal(ds.q_deg[3], [float(v) for v in rows[3][:6]])
    assert ds.L_mm[5] == float(rows[5][6]) and ds.D_mm[5] == float(rows[5][7])
    np.testing.assert_array_equal(ds.row, np.arange(1, 13))
    np.testing.assert_array_equal(ds.order, np.arange(12.0))
    assert ds.planes == ("P1",) and set(ds.sheet.tolist()) == {""}


def test_round_trip_with_seq_and_extra_columns(tmp_path: Path) -> None:
    rows = smooth_rows(15)
    header = [*HEADER, "seq", "temp", "note"]
    full = [
        r[:8] + ["A" if i % 2 else "B"] + [str(100 - i), f"{20 + i * 0.1:.1f}", f"n{i}"] for i, r in enumerate(rows)
    ]
    src = load_dataset(write_text(tmp_path / "in.csv", header, full))
    assert src.issues == ()
    np.testing.assert_array_equal(src.order, [100.0 - i for i in range(15)])
    assert src.extra["temp"].dtype == np.float64 and src.extra["note"].dtype.kind == "U"
    out = tmp_path / "out.csv"
    write_csv(src, out)
    assert out.read_text().splitlines()[0] == "q1,q2,q3,q4,q5,q6,L,D,plane,seq,temp,note"
    back = load_dataset(out)
    for name in ("q_deg", "L_mm", "D_mm", "plane", "order"):
        np.testing.assert_array_equal(getattr(back, name), getattr(src, name))
    assert set(back.extra) == {"seq", "temp", "note"}
    np.testing.assert_array_equal(back.extra["temp"], src.extra["temp"])
    np.testing.assert_array_equal(back.extra["note"], src.extra["note"])


def test_write_csv_from_arrays_round_trips_exact_floats(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(-170, 170, (20, 6))
    ds = Dataset.from_arrays(q, rng.uniform(100, 900, 20), rng.uniform(-5, 5, 20), ["P1"] * 10 + ["P2"] * 10)
    write_csv(ds, tmp_path / "arr.csv")
    back = load_dataset(tmp_path / "arr.csv")
    np.testing.assert_array_equal(back.q_deg, q)  # repr floats: bit-identical
    np.testing.assert_array_equal(back.L_mm, ds.L_mm)
    np.testing.assert_array_equal(back.order, ds.order)
    assert back.planes == ("P1", "P2")


def test_column_names_case_insensitive_and_default_plane(tmp_path: Path) -> None:
    header = [" Q1", "q2 ", "Q3", "q4", "q5", "q6", " l ", "D"]
    rows = [r[:8] for r in smooth_rows(10)]
    ds = load_dataset(write_text(tmp_path / "np.csv", header, rows), default_plane="floor")
    assert len(ds) == 10 and ds.planes == ("floor",)
    assert ds.L_mm[0] == float(rows[0][6])


def test_timestamp_column_gives_order_and_order_defaults_to_position_within_plane(tmp_path: Path) -> None:
    rows = smooth_rows(6)
    ts = [[*r, f"{1000.5 + 0.25 * i}"] for i, r in enumerate(rows)]
    ds = load_dataset(write_text(tmp_path / "ts.csv", [*HEADER, "Timestamp"], ts))
    np.testing.assert_allclose(ds.order, 1000.5 + 0.25 * np.arange(6))
    mixed = [r[:8] + [p] for r, p in zip(rows, ["A", "B", "A", "B", "B", "A"], strict=True)]
    ds2 = load_dataset(write_text(tmp_path / "mix.csv", HEADER, mixed))
    np.testing.assert_array_equal(ds2.order, [0, 0, 1, 1, 2, 2])


def test_semicolon_decimal_comma_and_bom(tmp_path: Path) -> None:
    rows = [[c.replace(".", ",") for c in r] for r in smooth_rows(10)]
    p = tmp_path / "eu.csv"
    p.write_bytes(("\ufeff" + "\n".join(";".join(r) for r in [HEADER, *rows]) + "\n").encode("utf-8"))
    ds = load_dataset(p)
    assert len(ds) == 10
    assert ds.q_deg[2, 1] == float(rows[2][1].replace(",", "."))
    fmt = by_kind(ds, "format")
    assert len(fmt) == 1 and "decimal commas read as decimal points" in fmt[0].message and not fmt[0].excluded


def test_tab_separated_utf16(tmp_path: Path) -> None:
    rows = smooth_rows(10)
    p = tmp_path / "export.txt"
    p.write_bytes(("\n".join("\t".join(r) for r in [HEADER, *rows]) + "\n").encode("utf-16"))
    ds = load_dataset(p)
    assert len(ds) == 10 and ds.D_mm[9] == float(rows[9][7])


# ------------------------------------------------------------------------------------------------ cell issues


def test_invalid_cells_are_excluded_with_row_and_column(tmp_path: Path) -> None:
    rows = smooth_rows(20)
    rows[2][2] = "1.2.3"  # row 3
    rows[4][6] = ""  # row 5
    rows[6][7] = "NaN"  # row 7
    rows[8][0] = "inf"  # row 9
    rows[10][3] = "-3599.899"  # row 11: |q| > 720
    rows[11][6] = "0"  # row 12: L must be > 0
    rows[12][7] = "299.2"  # row 13: |D| > 100
    rows[13][8] = ""  # row 14: empty plane
    rows[14][1] = '"2,5"'  # row 15: quoted decimal comma in a comma file
    ds = load_dataset(write_text(tmp_path / "bad.csv", HEADER, rows))
    got = {(i.row, i.column): i for i in ds.issues}
    assert set(got) == {
        (3, "q3"),
        (5, "L"),
        (7, "D"),
        (9, "q1"),
        (11, "q4"),
        (12, "L"),
        (13, "D"),
        (14, "plane"),
        (15, "q2"),
    }
    assert all(i.excluded and i.sheet is None for i in ds.issues)
    assert got[(3, "q3")].message == "line 4 (data row 3), column q3: not a number ('1.2.3')"
    assert got[(5, "L")].message == "line 6 (data row 5), column L: empty cell"
    assert got[(7, "D")].message == "line 8 (data row 7), column D: missing value ('NaN')"
    assert got[(9, "q1")].message == "line 10 (data row 9), column q1: not a finite number ('inf')"
    assert got[(11, "q4")].kind == "out_of_range" and "-3599.899" in got[(11, "q4")].message
    assert "720" in got[(11, "q4")].message
    assert got[(12, "L")].kind == "out_of_range" and "0 < L <= 10000 mm" in got[(12, "L")].message
    assert "|D| <= 100 mm" in got[(13, "D")].message
    assert got[(14, "plane")].message == "line 15 (data row 14), column plane: empty plane label"
    assert "decimal comma" in got[(15, "q2")].message
    assert len(ds) == 20 - 9
    assert not set(ds.row.tolist()) & {3, 5, 7, 9, 11, 12, 13, 14, 15}


def test_ranges_override(tmp_path: Path) -> None:
    rows = smooth_rows(12)
    rows[0][7] = "150.0"
    p = write_text(tmp_path / "r.csv", HEADER, rows)
    assert [(i.row, i.column) for i in load_dataset(p).issues] == [(1, "D")]
    ds = load_dataset(p, ranges=Ranges(D_abs_max_mm=200.0, L_max_mm=320.0))
    # D = 150 is now in range (only screened as a gross outlier, kept), but L above 320 mm is out of range
    d_issues = [i for i in ds.issues if i.column == "D"]
    assert [(i.row, i.kind, i.excluded) for i in d_issues] == [(1, "outlier", False)]
    l_issues = [i for i in ds.issues if i.column == "L"]
    n_high = sum(float(r[6]) > 320.0 for r in rows)
    assert n_high > 0 and len(l_issues) == n_high
    assert all(i.kind == "out_of_range" and i.excluded and "L <= 320 mm" in i.message for i in l_issues)
    assert len(ds) == 12 - n_high


def test_empty_rows_inner_reported_trailing_ignored(tmp_path: Path) -> None:
    rows = smooth_rows(12)
    text = "\n".join(",".join(r) for r in [HEADER, *rows[:5]]) + "\n\n" + "\n".join(",".join(r) for r in rows[5:])
    p = tmp_path / "gap.csv"
    p.write_text(text + "\n\n\n")
    ds = load_dataset(p)
    assert [(i.row, i.column, i.message) for i in ds.issues] == [(6, "", "line 7 (data row 6): empty row")]
    assert ds.row.tolist() == [1, 2, 3, 4, 5, *range(7, 14)]


def test_seq_must_be_integer(tmp_path: Path) -> None:
    rows = [[*r, str(i)] for i, r in enumerate(smooth_rows(10))]
    rows[4][9] = "4.5"
    ds = load_dataset(write_text(tmp_path / "s.csv", [*HEADER, "seq"], rows))
    assert [(i.row, i.column, i.message) for i in ds.issues] == [
        (5, "seq", "line 6 (data row 5), column seq: not an integer ('4.5')")
    ]
    assert len(ds) == 9


# ------------------------------------------------------------------------------------------------ duplicates, outliers


def test_duplicates_flagged_and_excluded_only_on_request(tmp_path: Path) -> None:
    rows = smooth_rows(20)
    rows.append(list(rows[3]))  # row 21 duplicates row 4
    other_plane = list(rows[5])
    other_plane[8] = "P2"
    rows.append(other_plane)  # row 22: same values on another plane: not a duplicate
    p = write_text(tmp_path / "dup.csv", HEADER, rows)
    ds = load_dataset(p)
    dups = by_kind(ds, "duplicate")
    assert [(i.row, i.excluded) for i in dups] == [(21, False)]
    assert "duplicate of line 5 (data row 4)" in dups[0].message
    assert len(ds) == 22 and 21 in ds.row
    ds2 = load_dataset(p, exclude_outliers=True)
    assert [(i.row, i.excluded) for i in by_kind(ds2, "duplicate")] == [(21, True)]
    assert len(ds2) == 21 and 21 not in ds2.row


def test_glitches_found_only_where_entered(tmp_path: Path) -> None:
    rows = smooth_rows(80, seed=3)
    rows[29][3] = rows[29][3].replace("-358.", "-359.")  # row 30: wrong digit in the wrist angle
    rows[49][7] = f"{float(rows[49][7]) * 10:.2f}"  # row 50: misplaced decimal point in D (still in range)
    rows[64][5] = "1" + rows[64][5]  # row 65: extra leading digit in q6
    p = write_text(tmp_path / "g.csv", HEADER, rows)
    ds = load_dataset(p)
    flagged = {(i.row, i.column) for i in ds.issues}
    assert flagged == {(30, "q4"), (50, "D"), (65, "q6")}
    assert all(i.kind in ("glitch", "outlier") and not i.excluded for i in ds.issues)
    assert "likely a data-entry error" in ds.issues[0].message
    assert len(ds) == 80
    ex = load_dataset(p, exclude_outliers=True)
    assert len(ex) == 77 and not {30, 50, 65} & set(ex.row.tolist())
    assert all(i.excluded for i in ex.issues)


def test_value_outlier_without_order_structure(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    q = np.column_stack([rng.uniform(-30, 30, 60) for _ in range(6)])
    rows = [[f"{v:.3f}" for v in q[i]] + ["400.0", f"{rng.uniform(1, 3):.3f}", "P1"] for i in range(60)]
    rows[10][6] = "4000.0"  # L typed with an extra zero; in range but far from all others
    ds = load_dataset(write_text(tmp_path / "v.csv", HEADER, rows))
    assert [(i.row, i.column, i.kind) for i in ds.issues] == [(11, "L", "outlier")]
    assert "robust SDs" in ds.issues[0].message


def test_screening_can_be_tightened(tmp_path: Path) -> None:
    rows = smooth_rows(80, seed=3)
    rows[29][3] = f"{float(rows[29][3]) + 0.25:.3f}"  # a small wrist glitch (a few typical steps)
    p = write_text(tmp_path / "g.csv", HEADER, rows)
    assert load_dataset(p, screening=Screening(spike_threshold=1e9, value_threshold=1e9)).issues == ()
    assert {(i.row, i.column) for i in load_dataset(p).issues} == {(30, "q4")}


def test_unit_heuristics(tmp_path: Path) -> None:
    rows = smooth_rows(20)
    rad = [[f"{np.deg2rad(float(v)) % (2 * np.pi) - np.pi:.5f}" for v in r[:6]] + [r[6], r[7], r[8]] for r in rows]
    ds = load_dataset(write_text(tmp_path / "rad.csv", HEADER, rad))
    units = by_kind(ds, "unit")
    assert [(i.row, i.column, i.excluded) for i in units] == [(0, "q1..q6", False)]
    assert "radians" in units[0].message and "degrees" in units[0].message
    m = [r[:6] + [f"{float(r[6]) / 1000:.5f}", r[7], r[8]] for r in rows]
    units = by_kind(load_dataset(write_text(tmp_path / "m.csv", HEADER, m)), "unit")
    assert [(i.column, "metres" in i.message) for i in units] == [("L", True)]
    assert by_kind(load_dataset(write_text(tmp_path / "ok.csv", HEADER, rows)), "unit") == []


# ------------------------------------------------------------------------------------------------ bad files


@pytest.mark.parametrize(
    ("name", "content", "expected"),
    [
        ("empty.csv", b"", ["empty.csv: file is empty"]),
        ("blank.csv", b"\n  \n\n", ["blank.csv: file is empty"]),
        ("hdr.csv", b"q1,q2,q3,q4,q5,q6,L,D,plane\n", ["hdr.csv: no data rows (header only)"]),
        (
            "samples.csv",
            b"q1,q2,q3,q4,q5,q6,plane\n1,2,3,4,5,6,P\n",
            ["samples.csv: missing columns: L, D (found: q1, q2, q3, q4, q5, q6, plane)"],
        ),
        ("nohead.csv", b"1,2,3,4,5,6,7,8\n", ["nohead.csv: missing columns: q1", "header row", "looks like data"]),
        ("pipe.csv", b"q1|q2|q3|q4|q5|q6|L|D\n1|2|3|4|5|6|7|8\n", ["pipe.csv: ", "wrong delimiter", "';' or tab"]),
        ("nul.csv", bytes(range(256)) * 8, ["nul.csv: binary data"]),
        ("ctrl.csv", bytes(range(1, 32)) * 100, ["ctrl.csv: binary data"]),
        ("data.xyz", b"q1,q2\n", ["data.xyz: unsupported file type ('.xyz')", ".csv", ".xlsx"]),
        ("README", b"q1,q2\n", ["README: unsupported file type (no extension)"]),
        ("old.xls", b"\xd0\xcf\x11\xe0" + b"\0" * 100, ["old.xls: legacy Excel .xls", "save it as .xlsx or .csv"]),
        ("fake.xlsx", b"q1,q2,q3\n1,2,3\n", ["fake.xlsx: not a valid .xlsx workbook", "CSV file renamed"]),
        ("broken.xlsx", b"PK\x03\x04" + b"\x01" * 200, ["broken.xlsx: not a valid .xlsx workbook"]),
        ("book.csv", b"PK\x03\x04" + b"\x01" * 200, ["book.csv: this is a ZIP/XLSX workbook", ".xlsx extension"]),
        (
            "comma.csv",
            b"q1,q2,q3,q4,q5,q6,L,D,plane\n1,5,2,3,4,5,6,7,8,P1\n",
            ["comma.csv: line 2 (data row 1): expected 9 fields, found 10", "decimal commas"],
        ),
        ("dupcol.csv", b"q1,Q1,q2,q3,q4,q5,q6,L,D\n", ["dupcol.csv: duplicate column 'Q1' (columns 1 and 2)"]),
        (
            "allbad.csv",
            b"q1,q2,q3,q4,q5,q6,L,D,plane\nx,2,3,4,5,6,7,8,P1\n1,2,3,4,5,6,7,,P1\n",
            ["allbad.csv: no valid rows (2 data rows; first problem: line 2 (data row 1), column q1: not a number ('x'))"],
        ),
    ],
)
def test_bad_files_give_clear_messages(name: str, content: bytes, expected: list[str]) -> None:
    with pytest.raises(DataFormatError) as info:
        load_dataset_bytes(content, name)
    msg = str(info.value)
    for part in expected:
        assert part in msg, msg
    assert isinstance(info.value, ValueError)


def test_too_many_fields_names_row(tmp_path: Path) -> None:
    rows = [",".join(r) for r in smooth_rows(10)]
    rows[6] += ",extra"
    p = tmp_path / "wide.csv"
    p.write_text("\n".join([",".join(HEADER), *rows]) + "\n")
    with pytest.raises(DataFormatError, match=r"^wide\.csv: line 8 \(data row 7\): expected 9 fields, found 10"):
        load_dataset(p)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match="nope.csv: file not found"):
        load_dataset(tmp_path / "nope.csv")
    (tmp_path / "dir.csv").mkdir()
    with pytest.raises(DataFormatError, match="dir.csv: is a directory"):
        load_dataset(tmp_path / "dir.csv")


def test_size_limit(tmp_path: Path) -> None:
    p = write_text(tmp_path / "big.csv", HEADER, smooth_rows(50))
    size = p.stat().st_size
    assert len(load_dataset(p, max_bytes=size)) == 50
    with pytest.raises(
        DataFormatError, match=rf"^big\.csv: file is .* MB, larger than the limit .*\({size - 1} bytes\)"
    ):
        load_dataset(p, max_bytes=size - 1)
    with pytest.raises(DataFormatError, match=r"^up\.csv: file is"):
        load_dataset_bytes(p.read_bytes(), "up.csv", max_bytes=100)


def test_upload_bytes_matches_path_loading(tmp_path: Path) -> None:
    rows = smooth_rows(30)
    rows[7][3] = "abc"
    p = write_text(tmp_path / "s.csv", HEADER, rows)
    a = load_dataset(p)
    b = load_dataset_bytes(p.read_bytes(), "C:\\fakepath/s.csv")
    np.testing.assert_array_equal(a.q_deg, b.q_deg)
    assert a.issues == b.issues and b.source == "s.csv"


# ------------------------------------------------------------------------------------------------ XLSX


def make_workbook(path: Path, sheets: dict[str, list[list[object]]]) -> Path:
    wb = openpyxl.Workbook()
    assert wb.active is not None
    wb.remove(wb.active)
    for title, rows in sheets.items():
        ws = wb.create_sheet(title)
        for r in rows:
            ws.append(r)
    wb.save(path)
    return path


def numeric_rows(n: int, seed: int = 0) -> list[list[object]]:
    return [[float(v) for v in r[:8]] for r in smooth_rows(n, seed=seed)]


def test_xlsx_sheet_per_plane_with_bad_cell(tmp_path: Path) -> None:
    p2 = numeric_rows(20, seed=2)
    p2[16][2] = "1.2.3"  # sheet HSR-P2 data row 17
    p2[3][0] = "  5.5 "  # numeric text is accepted
    sheets: dict[str, list[list[object]]] = {
        "HSR-P1": [HEADER[:8], *numeric_rows(15, seed=1)],
        "HSR-P2": [HEADER[:8], *p2],
        "notes": [["recorded by", "someone"]],
    }
    ds = load_dataset(make_workbook(tmp_path / "data.xlsx", sheets))
    assert ds.planes == ("HSR-P1", "HSR-P2")
    assert len(ds) == 15 + 19
    bad = [i for i in ds.issues if i.kind == "invalid"]
    assert [(i.sheet, i.row, i.column) for i in bad] == [("HSR-P2", 17, "q3")]
    assert bad[0].message == "sheet 'HSR-P2' line 18 (data row 17), column q3: not a number ('1.2.3')"
    ignored = by_kind(ds, "format")
    assert len(ignored) == 1 and "sheet 'notes'" in ignored[0].message and "ignored" in ignored[0].message
    assert ds.q_deg[ds.sheet == "HSR-P2"][3, 0] == 5.5
    np.testing.assert_array_equal(ds.row[ds.sheet == "HSR-P1"], np.arange(1, 16))


def test_xlsx_csv_layout_single_sheet_and_bytes(tmp_path: Path) -> None:
    rows: list[list[object]] = [[*r, "A" if i < 10 else 2, i * 0.5] for i, r in enumerate(numeric_rows(20))]
    p = make_workbook(tmp_path / "layout.xlsx", {"Sheet1": [[*HEADER, "timestamp"], *rows]})
    ds = load_dataset_bytes(p.read_bytes(), "layout.xlsx")
    assert ds.planes == ("A", "2")
    np.testing.assert_array_equal(ds.order, np.arange(20) * 0.5)
    assert set(ds.sheet.tolist()) == {"Sheet1"} and ds.issues == ()


def test_xlsx_formula_without_cached_value_and_missing_columns(tmp_path: Path) -> None:
    rows = numeric_rows(12)
    rows[4][6] = "=250+1"  # openpyxl stores a formula without a cached value
    ds = load_dataset(make_workbook(tmp_path / "f.xlsx", {"P": [HEADER[:8], *rows]}))
    assert [(i.row, i.column) for i in ds.issues] == [(5, "L")]
    assert "formula without a cached value ('=250+1')" in ds.issues[0].message
    bad = make_workbook(tmp_path / "m.xlsx", {"P": [HEADER[:7], *[r[:7] for r in rows]]})
    with pytest.raises(DataFormatError, match=r"^m\.xlsx: sheet 'P': missing columns: D \(found: q1, .*, L\)$"):
        load_dataset(bad)
    empty = make_workbook(tmp_path / "e.xlsx", {"Empty": []})
    with pytest.raises(DataFormatError, match=r"^e\.xlsx: no sheet with columns q1.*sheet 'Empty' is empty"):
        load_dataset(empty)


# ------------------------------------------------------------------------------------------------ HSR-P

# Data-entry errors of the public HSR-P file (see the report of robocal.io): (sheet, row, column, kind).
HSRP_INVALID = {
    ("HSR-P1", 125, "q4", "out_of_range"),  # -3599.899 between -359.900 and -359.898: extra digit
    ("HSR-P1", 144, "D", "out_of_range"),  # 299.2 between 2.847 and 3.089: decimal point lost (2.992)
    ("HSR-P2", 116, "D", "out_of_range"),  # 110.011 between 9.912 and 10.127: extra digit (10.011)
}
HSRP_GLITCHES = {
    ("HSR-P1", 73, "q4"),  # -359.277 between -359.867 and -359.834
    ("HSR-P1", 125, "D"),  # 3.471 between 2.577 and 2.401 (2.471); the row is already excluded for q4
    ("HSR-P1", 745, "q4"),  # -359.855 between -359.592 and -359.585
    ("HSR-P2", 26, "q4"),  # -359.227 between -358.218 and -358.238 (-358.227)
    ("HSR-P2", 177, "q6"),  # 199.822 between 19.808 and 19.846 (19.822)
    ("HSR-P2", 275, "q4"),  # -359.268 between -358.284 and -358.255 (-358.268)
    ("HSR-P2", 417, "q4"),  # -358.2291 between -358.281 and -358.298 (-358.291, extra digit)
    ("HSR-P2", 468, "q4"),  # -358.864 between -358.185 and -358.211
    ("HSR-P2", 706, "q4"),  # -358.306 between -358.193 and -358.172
    ("HSR-P3", 172, "q4"),  # -358.8 between -358.214 and -358.210
}


@pytest.mark.hsrp
def test_hsrp_loads_three_planes_and_flags_entry_errors(hsrp_path: Path) -> None:
    ds = load_dataset(hsrp_path)
    assert ds.planes == ("HSR-P1", "HSR-P2", "HSR-P3")
    counts = {p: int(np.sum(ds.plane == p)) for p in ds.planes}
    assert counts == {"HSR-P1": 798, "HSR-P2": 799, "HSR-P3": 803}
    assert {(i.sheet, i.row, i.column, i.kind) for i in ds.issues if i.excluded and i.kind != "glitch"} == HSRP_INVALID
    assert {(i.sheet, i.row, i.column) for i in ds.issues if i.kind in ("glitch", "outlier")} == HSRP_GLITCHES
    assert len(ds.issues) == len(HSRP_INVALID) + len(HSRP_GLITCHES)  # nothing else: no unit/duplicate warnings
    p2 = ds.plane == "HSR-P2"
    assert ds.q_deg[p2][ds.row[p2] == 177, 5].tolist() == [199.822]  # kept (flagged only) by default
    assert np.all(np.abs(ds.q_deg[:, 3] + 359.0) < 1.0)


@pytest.mark.hsrp
def test_hsrp_exclude_outliers(hsrp_path: Path) -> None:
    ds = load_dataset(hsrp_path, exclude_outliers=True)
    newly = {(s, r) for s, r, _ in HSRP_GLITCHES} - {(s, r) for s, r, _, _ in HSRP_INVALID}
    assert len(newly) == 9
    assert len(ds) == 2400 - len(newly)
    kept = set(zip(ds.sheet.tolist(), ds.row.tolist(), strict=True))
    assert not kept & newly
    assert all(i.excluded for i in ds.issues)
    assert float(np.max(ds.q_deg[:, 5])) < 40.0


# ------------------------------------------------------------------------------------------------ readers agree


def _pandas_c_reader(text: str, delim: str = ",") -> list[list[str]]:
    """The reader robocal used before issue 21.9 (pandas' C reader, every cell as text): the reference."""
    pd = pytest.importorskip("pandas")
    frame = pd.read_csv(io.StringIO(text), sep=delim, header=None, dtype=str, keep_default_na=False,
                        na_filter=False, skip_blank_lines=False, engine="c", quotechar='"')
    return [list(r) for r in frame.to_numpy(dtype=object)]


@pytest.mark.parametrize("text", [
    'a,b,c\n1,,3\n"x,y", 2 ,NA\n,,\nnan,null,\n"multi\nline",5,6\n',
    "a,b\n1,2\n\n3,4\n",  # a blank line keeps its row number (a row of empty cells)
    "a,b,c\n1,2\n\n3,4,5\n",  # with a blank line, a short row gets empty cells
    'a,b\n"a"b,c\n a ," b"\n"x""y",2\n"ab" ,c\nx"y,2\n',
    "a,b\r\n1,2\r\n\r\n3,4\r\n",
    "a,b\r1,2\r3,4\r",
    'a,b\n"1",2\n3\n',  # quoted: a short row gets empty cells
])
def test_csv_reader_reads_as_pandas_c_reader(text: str) -> None:
    """The csv-module reader (and the str-split one of unquoted text) gives the cells pandas' C reader gave
    (issue 21.9: no pandas on the CSV path)."""
    from robocal.io.readers import _columns_of_text, _records

    ref = _pandas_c_reader(text)
    assert _records(text, ",", "t.csv") == ref
    header, cols = _columns_of_text(text, ",", "t.csv")
    assert [header, *map(list, zip(*cols, strict=True))] == ref
    if '"' not in text and "\r" not in text:  # line ends do not matter
        crlf_header, crlf_cols = _columns_of_text(text.replace("\n", "\r\n"), ",", "t.csv")
        assert [crlf_header, *map(list, zip(*crlf_cols, strict=True))] == ref


def test_csv_reader_refuses_ragged_rows_as_before() -> None:
    from robocal.io.readers import _columns_of_text, _records

    # no quotes and no blank line: a table must be rectangular; the row named as the editor shows it
    with pytest.raises(DataFormatError, match=r"^r\.csv: line 2 \(data row 1\): expected 2 fields, found 3 \(decimal"):
        _records("a,b\n1,2,3\n", ",", "r.csv")
    for read in (_records, _columns_of_text):
        with pytest.raises(DataFormatError, match=r"^r\.csv: line 3 \(data row 2\): expected 2 fields, found 1$"):
            read("a,b\n1,2\n3\n", ",", "r.csv")
        with pytest.raises(DataFormatError, match=r"^r\.csv: line 4 \(data row 3\): expected 2 fields, found 3"):
            read("a,b\n1,2\n\n3,4,5\n", ",", "r.csv")
    with pytest.raises(DataFormatError, match=r"^r\.csv: line 4 \(data row 3\): expected 2 fields, found 3"):
        _records('a,b\n"1",2\n\n3,4,5\n', ",", "r.csv")
    # a quote opened and never closed, in a file pandas read (a blank line): refused as pandas refused it
    with pytest.raises(DataFormatError, match=r"EOF inside string starting at row 3\)$"):
        _records('a,b\n1,2\n\n1,"2\n', ",", "r.csv")
    assert _records('a,b\n1,"2\n', ",", "r.csv") == [["a", "b"], ["1", "2\n"]]  # no blank line: read to the end


def test_number_parsing_keeps_pandas_semantics() -> None:
    """Cells read as numbers exactly where ``pd.to_numeric`` read them, with the same values (issue 14.9, 21.9)."""
    pd = pytest.importorskip("pandas")

    from robocal.io._common import _Ctx
    from robocal.io.parsing import _is_empty, _numbers, _strip

    cells = ["1", "1.5", "-2e3", "+.5", "5.", "inf", "-inf", "Infinity", "-Infinity", "nan", "NaN", "1_000", "１２",
             "1,5", "0x10", "1e", "e5", "1d3", "٣", "1.5f", "INF", "+nan", "1e+05", "--1", ".", "", "null", "true",
             "½", "𝟙", "12x345", "a", "-0", "1e500", "-1e500", "1e-400", "00012", "0.1000000000000000055511151231257827"]
    rng = np.random.default_rng(0)
    cells += ["".join(rng.choice(list("0123456789.+-eEinfatyx _"), size=rng.integers(1, 7))) for _ in range(500)]
    ctx = _Ctx(filename="t.csv", decimal_comma=False, ranges=Ranges(), default_plane="P1")
    ref = pd.to_numeric(pd.Series(cells, dtype=object), errors="coerce").to_numpy(dtype=float) + 0.0
    vals, empty = _numbers(cells, ctx)  # a column with non-numbers: read cell by cell
    np.testing.assert_array_equal(vals, ref)
    assert (empty == (np.asarray(cells) == "")).all()
    plain = np.isfinite(ref) & np.asarray([c.isascii() and "_" not in c for c in cells])
    fast, _ = _numbers([c for c, k in zip(cells, plain, strict=True) if k], ctx)  # read at once
    np.testing.assert_array_equal(fast, ref[plain])
    raw = ["", " ", "\t", " x ", "1", "\u3000", "\u00a0"]
    assert (~_is_empty(_strip(raw))).tolist() == [r.strip() != "" for r in raw]


def test_latin1_file_is_read_with_a_notice(tmp_path: Path) -> None:
    rows = [[*r, "café"] for r in smooth_rows(10)]
    p = tmp_path / "lat.csv"
    p.write_bytes(("\n".join(",".join(r) for r in [[*HEADER, "note"], *rows]) + "\n").encode("latin-1"))
    ds = load_dataset(p)
    assert len(ds) == 10 and ds.extra["note"][0] == "café"
    assert [(i.kind, i.row, "Latin-1" in i.message) for i in ds.issues] == [("format", 0, True)]
