"""A small document model and its three backends: plain text (terminal), markdown (Rerun viewer, files) and HTML
fragments (the self-contained report, app pages).

A :class:`Document` is a title and :class:`Section` s; a section holds blocks — :class:`Paragraph` (with a tone:
plain, good, bad, warn, info), :class:`Bullets` and :class:`Table` (every cell already formatted text, never
empty: ``—`` stands for "no value"). Section ``notes`` are footnotes (literature references, definitions): shown in
markdown and HTML, left out of the terminal text. :class:`Column` ``help`` becomes an HTML tooltip. Nothing here
knows about calibration results (:mod:`robocal.report` builds the documents). Standard library only.
"""

from __future__ import annotations

import html
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

TONES = ("plain", "good", "bad", "warn", "info")
NO_VALUE = "—"

__all__ = [
    "HTML_CSS", "NO_VALUE", "TONES", "Bullets", "Column", "Document", "Paragraph", "Section", "Table", "fmt", "html_block",
    "md_escape", "md_table", "to_html", "to_markdown", "to_text",
]  # fmt: skip


@dataclass(frozen=True)
class Column:
    """A table column: ``name`` and ``unit`` make the header (``name (unit)``); ``help`` is a tooltip; numbers are
    right-aligned (``numeric``)."""

    name: str
    unit: str = ""
    help: str = ""
    numeric: bool = False

    @property
    def header(self) -> str:
        return f"{self.name} ({self.unit})" if self.unit else self.name


@dataclass(frozen=True)
class Table:
    """Rows of formatted cells (one per column)."""

    columns: tuple[Column, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""

    def __post_init__(self) -> None:
        for i, r in enumerate(self.rows):
            if len(r) != len(self.columns):
                raise ValueError(f"table row {i} has {len(r)} cells for {len(self.columns)} columns")

    @property
    def headers(self) -> list[str]:
        return [c.header for c in self.columns]

    def records(self) -> list[dict[str, str]]:
        """One dict per row, header → cell (a DataFrame's records)."""
        return [dict(zip(self.headers, r, strict=True)) for r in self.rows]


@dataclass(frozen=True)
class Paragraph:
    text: str
    tone: str = "plain"

    def __post_init__(self) -> None:
        if self.tone not in TONES:
            raise ValueError(f"tone must be one of {', '.join(TONES)}, got {self.tone!r}")


@dataclass(frozen=True)
class Bullets:
    items: tuple[str, ...]


Block = Paragraph | Bullets | Table


@dataclass(frozen=True)
class Section:
    """``key`` names the section for callers that place figures after it."""

    key: str
    title: str
    blocks: tuple[Block, ...]
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Document:
    title: str
    sections: tuple[Section, ...] = field(default=())

    def section(self, key: str) -> Section | None:
        return next((s for s in self.sections if s.key == key), None)


def sig(v: float | None, digits: int = 4) -> str:
    """A number of any magnitude with ``digits`` significant digits (an observability index can be 1e-8);
    ``—`` for None, NaN or inf."""
    if v is None or not math.isfinite(float(v)):
        return NO_VALUE
    return f"{float(v):.{digits}g}"


def fmt(v: float | int | None, digits: int = 3, *, signed: bool = False, unit: str = "") -> str:
    """A number as a cell: fixed ``digits`` decimals (``+`` when ``signed``), ``unit`` appended; ``—`` for None,
    NaN or inf."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return NO_VALUE
    if isinstance(v, int) and not isinstance(v, bool):
        s = f"{v:+d}" if signed else str(v)
    else:
        s = f"{float(v):+.{digits}f}" if signed else f"{float(v):.{digits}f}"
        if float(s) == 0.0:  # no "-0.000"
            s = s.replace("-", "+" if signed else "", 1)
    return f"{s} {unit}" if unit else s


# ---------------------------------------------------------------------------------------------- text
def _text_table(t: Table, indent: str) -> list[str]:
    heads = t.headers
    widths = [max([len(h)] + [len(r[j]) for r in t.rows]) for j, h in enumerate(heads)]

    def line(cells: Sequence[str]) -> str:
        parts = [c.rjust(w) if col.numeric else c.ljust(w) for c, w, col in zip(cells, widths, t.columns, strict=True)]
        return (indent + "  ".join(parts)).rstrip()

    out = [indent + t.caption] if t.caption else []
    out += [line(heads), indent + "  ".join("-" * w for w in widths)]
    out += [line(r) for r in t.rows]
    return out


def to_text(doc: Document) -> str:
    """Plain text for a terminal (no footnotes)."""
    out = [doc.title, "=" * len(doc.title)]
    for s in doc.sections:
        out += ["", s.title]
        for b in s.blocks:
            if isinstance(b, Paragraph):
                prefix = {"good": "✓ ", "bad": "✗ ", "warn": "! "}.get(b.tone, "")
                out.append("  " + prefix + b.text)
            elif isinstance(b, Bullets):
                out += [f"  - {it}" for it in b.items]
            else:
                out += _text_table(b, "  ")
    return "\n".join(out) + "\n"


# ------------------------------------------------------------------------------------------ markdown
def md_escape(s: object) -> str:
    """Text safe inside a markdown table cell (``|`` escaped, one line)."""
    return str(s).replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def _md_table(t: Table) -> list[str]:
    out = [f"_{md_escape(t.caption)}_", ""] if t.caption else []
    out.append("| " + " | ".join(md_escape(h) for h in t.headers) + " |")
    out.append("|" + "|".join("---:" if c.numeric else "---" for c in t.columns) + "|")
    out += ["| " + " | ".join(md_escape(c) for c in r) + " |" for r in t.rows]
    return out


def md_table(t: Table) -> str:
    """One table as markdown (its caption in italics above it; cells escaped and on one line, so long sentences
    wrap where a dataframe would cut them off)."""
    return "\n".join(_md_table(t))


def to_markdown(doc: Document, level: int = 1) -> str:
    """Markdown: the title at heading ``level``, sections one below; good/bad/warn paragraphs in bold."""
    h = "#" * level
    out = [f"{h} {doc.title}"]
    for s in doc.sections:
        out += ["", f"{h}# {s.title}"]
        for b in s.blocks:
            out.append("")
            if isinstance(b, Paragraph):
                out.append(f"**{b.text}**" if b.tone in ("good", "bad", "warn") else b.text)
            elif isinstance(b, Bullets):
                out += [f"- {it}" for it in b.items]
            else:
                out += _md_table(b)
        for n in s.notes:
            out += ["", f"_{md_escape(n)}_"]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------------------------------------- HTML
HTML_CSS = """
.rc-doc table{border-collapse:collapse;font-size:.85rem;margin:.5rem 0;display:block;overflow-x:auto;max-width:100%}
.rc-doc td,.rc-doc th{border:1px solid #ccc;padding:.25rem .5rem;text-align:left;vertical-align:top}
.rc-doc td.num,.rc-doc th.num{text-align:right;white-space:nowrap}.rc-doc th{background:#f4f4f4}
.rc-doc th[title]{text-decoration:underline dotted;cursor:help}
.rc-doc .good{background:#e6f4ea;border:2px solid #34a853;padding:.8rem;font-weight:600}
.rc-doc .bad{background:#fce8e6;border:2px solid #d93025;padding:.8rem;font-weight:600}
.rc-doc .warn{background:#fef7e0;border:2px solid #f9ab00;padding:.8rem;font-weight:600}
.rc-doc .info{background:#e8f0fe;border:1px solid #4285f4;padding:.6rem}
.rc-doc .note{font-size:.8rem;color:#555}
"""


def _html_table(t: Table) -> str:
    e = html.escape

    def th(c: Column) -> str:
        cls = " class='num'" if c.numeric else ""
        tip = f" title='{e(c.help, quote=True)}'" if c.help else ""
        return f"<th{cls}{tip}>{e(c.header)}</th>"

    head = "".join(th(c) for c in t.columns)
    td = ["<td class='num'>" if c.numeric else "<td>" for c in t.columns]
    body = "".join("<tr>" + "".join(f"{o}{e(v)}</td>" for o, v in zip(td, r, strict=True)) + "</tr>" for r in t.rows)
    cap = f"<caption>{e(t.caption)}</caption>" if t.caption else ""
    return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def html_block(b: Block) -> str:
    """One block as an HTML fragment (text escaped)."""
    e = html.escape
    if isinstance(b, Paragraph):
        return f"<p class='{b.tone}'>{e(b.text)}</p>" if b.tone != "plain" else f"<p>{e(b.text)}</p>"
    if isinstance(b, Bullets):
        return "<ul>" + "".join(f"<li>{e(it)}</li>" for it in b.items) + "</ul>"
    return _html_table(b)


def to_html(doc: Document, after: Mapping[str, Iterable[str]] | None = None, title_level: int = 1) -> str:
    """An HTML fragment (``<div class='rc-doc'>``; style it with :data:`HTML_CSS`). ``after`` maps a section key
    to raw HTML (figures) placed at the end of that section; it is not escaped."""
    e = html.escape
    after = after or {}
    hn, hs = f"h{title_level}", f"h{title_level + 1}"
    parts = [f"<div class='rc-doc'><{hn}>{e(doc.title)}</{hn}>"]
    for s in doc.sections:
        parts.append(f"<section id='{e(s.key, quote=True)}'><{hs}>{e(s.title)}</{hs}>")
        parts += [html_block(b) for b in s.blocks]
        parts += [f"<p class='note'>{e(n)}</p>" for n in s.notes]
        parts += list(after.get(s.key, ()))
        parts.append("</section>")
    parts.append("</div>")
    return "\n".join(parts)
