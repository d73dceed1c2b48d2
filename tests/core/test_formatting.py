"""`harness.core.formatting`: every report's numbers, intervals, KM medians and Markdown tables, said once."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from harness.core.formatting import (
    fixed,
    general,
    interval_text,
    km_text,
    markdown_lines,
    markdown_table,
    p_value,
    plain,
    share,
    short,
)
from harness.core.survival import KMMedian


def test_a_markdown_table_is_a_compact_pipe_table() -> None:
    table = markdown_table(["config", "paper", "paper"], [["m1", 640, None], ["m2 best", "-", 0.25]])
    assert table == "| config | paper | paper |\n|---|---|---|\n| m1 | 640 | None |\n| m2 best | - | 0.25 |"


def test_a_markdown_table_reads_as_tabulate_s_pipe_table_without_the_padding() -> None:
    """The same cells, row by row, as pandas' default ``to_markdown`` (tabulate's padded ``pipe``)."""
    header, rows = ["learner", "IQM [95% CI]"], [["PPO", "0.25 [0.10, 0.40]"], ["Q-learning (masked)", "1.00"]]
    padded = pd.DataFrame(rows, columns=header).to_markdown(index=False, tablefmt="pipe", disable_numparse=True)

    def cells(text: str) -> list[list[str]]:
        return [[c.strip() for c in line.strip("|").split("|")] for line in text.splitlines()]

    ours = cells(markdown_table(header, rows))
    theirs = cells(padded)
    assert ours[0] == theirs[0] and ours[2:] == theirs[2:]
    assert set("".join(theirs[1])) == {"-", ":"} and ours[1] == ["---"] * 2


def test_a_table_without_rows_is_its_header_and_rule() -> None:
    assert markdown_lines(["a", "b"], []) == ["| a | b |", "|---|---|"]


@pytest.mark.parametrize(("formatter", "value", "text"), [
    (plain, 30.0, "30"), (plain, 30.5, "30.5"), (plain, "yes", "yes"), (plain, math.nan, "-"), (plain, None, "-"),
    (fixed, 0.256, "0.26"), (fixed, math.inf, "-"), (short, 250.0, "250"), (short, 252.46, "252.5"),
    (general, 12.0, "12"), (general, 0.0412, "0.0412"), (p_value, 0.51234, "0.512"), (p_value, None, "-"),
    (share, 0.5, "50%"), (share, math.nan, "-"),
])
def test_each_number_format_on_known_values(formatter, value, text) -> None:
    assert formatter(value) == text


def test_an_interval_is_the_point_then_its_bounds_in_brackets() -> None:
    assert interval_text("0.25", "0.10", "0.40") == "0.25 [0.10, 0.40]"


@pytest.mark.parametrize(("km", "options", "text"), [
    (KMMedian(200.0, 100.0, 300.0), {}, "200 [100, 300]"),
    (KMMedian(200.0, 100.0, None), {"prefix": "KM "}, "KM 200 [100, -]"),
    (KMMedian(None, 400.0, None), {}, "not reached"),
    (KMMedian(None, 400.0, None), {"low_when_not_reached": True}, "not reached [400, -]"),
    (KMMedian(None, None, None), {"not_reached": "KM not reached", "low_when_not_reached": True}, "KM not reached"),
])
def test_a_km_median_reads_median_and_bounds_or_not_reached(km: KMMedian, options: dict, text: str) -> None:
    assert km_text(km, plain, **options) == text
