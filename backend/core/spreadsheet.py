"""CSV cells that a spreadsheet shows rather than runs: the text of agents and volunteers is written into them."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
"""The first characters that make a spreadsheet read a cell as a formula (OWASP's list for CSV injection)."""


def inert(row: Iterable[Any]) -> list[Any]:
    """The row's cells, with an apostrophe before each text that starts like a formula (a spreadsheet shows the text
    after it as it is); numbers and other texts unchanged."""
    return ["'" + cell if isinstance(cell, str) and cell.startswith(FORMULA_STARTS) else cell for cell in row]
