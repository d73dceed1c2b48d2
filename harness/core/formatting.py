"""How every report prints its numbers and tables, said once: numbers, intervals, Kaplan-Meier medians and
Markdown tables (pandas' ``DataFrame.to_markdown``, which formats through tabulate).

It sits in ``core``, below the sweeps, because ``harness sweep`` itself writes a report (``trend_table.md``,
`harness.sweep.table`) beside the analyses of `harness.reports`; both print through the functions here.

Every formatter returns "-" for a missing value (None or NaN), the reports' one sign for "nothing here".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import pandas as pd
from tabulate import TableFormat

from harness.core.survival import KMMedian

#: What a table cell says for a missing value.
MISSING = "-"


def _row(cells: Sequence[str], widths: Sequence[int], aligns: Sequence[str | None]) -> str:
    """One table row as ``| a | b |``: cells as they are, not padded to their column's width."""
    return "| " + " | ".join(cells) + " |"


#: GitHub's pipe table (tabulate's ``pipe``) without padding every cell to its column's width: ``| a | b |``
#: over ``|---|---|``. A padded table reads the same once rendered, but an unpadded one keeps a change to one
#: number a one-line diff in the committed reports.
COMPACT_PIPE = TableFormat(lineabove=None, linebelowheader=lambda widths, aligns: "|" + "---|" * len(widths),
                           linebetweenrows=None, linebelow=None, headerrow=_row, datarow=_row, padding=0,
                           with_header_hide=None)


def missing(value: Any) -> bool:
    """Whether ``value`` is missing: None, or a float NaN."""
    return value is None or (isinstance(value, float) and math.isnan(value))


def plain(value: Any) -> str:
    """A value as it reads: a whole float without its ``.0`` (``30.0`` -> ``30``), anything else by ``str``."""
    if missing(value):
        return MISSING
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def fixed(value: float | None, digits: int = 2) -> str:
    """``value`` with ``digits`` decimals (``0.25`` -> ``0.25``, ``3`` -> ``3.00``); "-" for a missing or
    infinite value."""
    return MISSING if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def short(value: float | None) -> str:
    """A whole number without decimals, any other with one (``250.0`` -> ``250``, ``252.5`` -> ``252.5``)."""
    if missing(value):
        return MISSING
    return str(int(value)) if float(value).is_integer() else f"{value:.1f}"


def general(value: float | None) -> str:
    """``value`` in Python's ``g`` format (``12.0`` -> ``12``, ``0.0412`` -> ``0.0412``)."""
    return MISSING if missing(value) else f"{value:g}"


def p_value(value: float | None) -> str:
    """A p-value to three significant digits (``0.000123`` -> ``0.000123``, ``0.51234`` -> ``0.512``)."""
    return MISSING if missing(value) else f"{value:.3g}"


def share(value: float | None) -> str:
    """A fraction as a whole percentage (``0.5`` -> ``50%``)."""
    return MISSING if missing(value) else f"{value:.0%}"


def interval_text(point: str, low: str, high: str) -> str:
    """An estimate with its interval, as every report prints one: ``point [low, high]`` (each already
    formatted)."""
    return f"{point} [{low}, {high}]"


def km_text(km: KMMedian, number: Callable[[float], str], *, not_reached: str = "not reached", prefix: str = "",
            low_when_not_reached: bool = False) -> str:
    """A Kaplan-Meier median (`harness.core.survival.km_median`) as the reports print it:
    ``{prefix}median [low, high]``, with "-" for a bound not reached, or ``not_reached`` when the median is not
    reached (followed by ``[low, -]`` when ``low_when_not_reached`` and the lower bound is reached). ``number``
    formats each value."""
    def bound(value: float | None) -> str:
        return MISSING if value is None else number(value)

    if km.median is None:
        if low_when_not_reached and km.low is not None:
            return f"{not_reached} [{bound(km.low)}, {MISSING}]"
        return not_reached
    return prefix + interval_text(number(km.median), bound(km.low), bound(km.high))


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A Markdown table of ``header`` over ``rows`` (`COMPACT_PIPE`), without a final newline.

    Cells are printed as given (``str`` of each; numbers are formatted by the caller, so tabulate's number
    parsing and alignment are off). A header may name a column twice (the trend table's "paper" columns)."""
    frame = pd.DataFrame([[str(cell) for cell in row] for row in rows], columns=pd.Index(list(header)))
    return frame.to_markdown(index=False, tablefmt=COMPACT_PIPE, disable_numparse=True, stralign=None,
                             numalign=None)


def markdown_lines(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
    """`markdown_table` as its lines (header, rule, one per row), for a report assembled line by line."""
    return markdown_table(header, rows).split("\n")
