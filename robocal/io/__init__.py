"""Data import and validation: CSV / XLSX measurement files → :class:`robocal.data.Dataset`.

Formats
-------
* CSV (``.csv``, ``.tsv``, ``.txt``): header row with columns ``q1..q6`` (deg), ``L`` (mm), ``D`` (mm), ``plane``
  (label), optional ``timestamp`` (s) or ``seq`` (integer) giving the sample order within its recording, and any
  extra columns (kept in ``Dataset.extra``). Names are case-insensitive and whitespace-stripped. Delimiter ``,``,
  ``;`` or tab (sniffed from the header); decimal commas are accepted in ``;``/tab files (reported as an issue).
  UTF-8 (with or without BOM), UTF-16 (with or without BOM) or, failing UTF-8, Latin-1 (reported).
  Without a ``plane`` column every row gets ``default_plane``.
* XLSX (``.xlsx``, ``.xlsm``): every sheet with a ``q1..q6, L, D`` header is read; without a ``plane`` column the
  sheet name is the plane label (the HSR-P layout), otherwise the CSV layout applies per sheet.
* Candidate poses (:func:`load_candidates`): the same formats with ``q1..q6`` and an optional ``plane``; L and D
  are not needed.

Rows are numbered twice: ``row``, the 1-based data row of the file (of its sheet for XLSX, header not counted), and
``line``, the row as the user's editor or spreadsheet shows it (header and leading blank lines counted; the Excel
row for XLSX). Every message names a row as ``line L (data row R)``.

Validation never fits or drops silently: every problem is a :class:`robocal.data.DataIssue`. Invalid cells
(empty, not a number, not finite, out of :class:`Ranges`) always exclude their row. Exact duplicates and gross
outliers (see :mod:`robocal.io.screening`) are reported and excluded only with ``exclude_outliers=True``.
:func:`data_warnings` condenses the issues of weight (unit look-alikes, encodings, excluded and suspect rows) into
one-line :class:`DataWarning` records to show before calibrating.

Files that cannot be read as a table raise :class:`DataFormatError` (a ``ValueError``) whose message names the file
and, where applicable, sheet, line and column. Shapes are bounded before cells are parsed: at most ``MAX_BYTES``
bytes and ``MAX_COLUMNS`` columns. Parsing is data-only (no eval, no pickle, no formulas evaluated; XLSX formula
cells give their cached value). CSV text is read with the standard library's csv module and numpy (no pandas:
``robocal calibrate``, ``predict`` and ``select`` start quickly); openpyxl is imported only for a workbook.

Modules: ``readers`` (bytes → text tables), ``parsing`` (tables → numbers and validity), ``screening``
(duplicates, outliers, units), ``load`` (the public loaders), ``writers`` (CSV, atomic writes), ``summary``
(warnings). openpyxl (and pandas, for the app's tables: ``writers.columns_frame``) are used only inside this package.
"""

from ._common import MAX_BYTES, MAX_COLUMNS, DataFormatError, Ranges
from .load import load_candidates, load_candidates_bytes, load_dataset, load_dataset_bytes
from .screening import Screening
from .summary import DataWarning, data_warnings
from .writers import columns_csv, write_csv, write_text_atomic

__all__ = [
    "MAX_BYTES",
    "MAX_COLUMNS",
    "DataFormatError",
    "DataWarning",
    "Ranges",
    "Screening",
    "columns_csv",
    "data_warnings",
    "load_candidates",
    "load_candidates_bytes",
    "load_dataset",
    "load_dataset_bytes",
    "write_csv",
    "write_text_atomic",
]
