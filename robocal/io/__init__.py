"""Data import and validation: CSV / XLSX measurement files → :class:`robocal.data.Dataset`.

Formats
-------
* CSV (``.csv``, ``.tsv``, ``.txt``): header row with columns ``q1..q6`` (deg), ``L`` (mm), ``D`` (mm), ``plane``
  (label), optional ``timestamp`` (s) or ``seq`` (integer) giving the sample order within its recording, and any
  extra columns (kept in ``Dataset.extra``). Names are case-insensitive and whitespace-stripped. Delimiter ``,``,
  ``;`` or tab (sniffed from the header); decimal commas are accepted in ``;``/tab files (reported as an issue).
  Without a ``plane`` column every row gets ``default_plane``.
* XLSX (``.xlsx``, ``.xlsm``): every sheet with a ``q1..q6, L, D`` header is read; without a ``plane`` column the
  sheet name is the plane label (the HSR-P layout), otherwise the CSV layout applies per sheet.

Validation never fits or drops silently: every problem is a :class:`robocal.data.DataIssue` with the 1-based data
row of the file (of its sheet for XLSX, header not counted). Invalid cells (empty, not a number, not finite, out of
:class:`Ranges`) always exclude their row. Exact duplicates and gross outliers are reported and excluded only with
``exclude_outliers=True``. Outlier screening (per sheet and plane, per column, in recording order, see
:class:`Screening`) has two detectors:

* ``glitch``: a value that jumps away from a centred 5-sample running median and back, by more than
  ``spike_threshold`` times the typical step of that column (90th percentile of |Δ| between consecutive samples).
  The recording moves smoothly enough that a genuine motion never does this to one column alone, while typing
  errors (a missing decimal point, an extra or wrong digit) do.
* ``outlier``: a value more than ``value_threshold`` robust standard deviations (1.4826·MAD) from the column median
  of its plane; this also works for unordered pose sets.

Large CSV files are read with pandas' pyarrow engine and pyarrow number casting when the file is regular (falling
back to the exact C reader / ``pd.to_numeric`` otherwise, with identical results).

Files that cannot be read as a table raise :class:`DataFormatError` (a ``ValueError``) whose message names the file
and, where applicable, sheet, row and column. Parsing is data-only (no eval, no pickle, no formulas evaluated;
XLSX formula cells give their cached value).
"""

from ._common import DataFormatError, Ranges
from .load import load_dataset, load_dataset_bytes, write_csv
from .screening import Screening

__all__ = [
    "DataFormatError",
    "Ranges",
    "Screening",
    "load_dataset",
    "load_dataset_bytes",
    "write_csv",
]
