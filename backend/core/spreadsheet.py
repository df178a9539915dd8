"""CSV cells that a spreadsheet shows rather than runs: the text of agents and volunteers is written into them."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

FORMULA_STARTS = frozenset("=+-@\t\r")
"""The first characters that make a spreadsheet read a cell as a formula (OWASP's list for CSV injection)."""


def inert_text(text: str) -> str:
    """The text, with an apostrophe before it if it starts like a formula (a spreadsheet shows what follows as text)."""
    return "'" + text if text[:1] in FORMULA_STARTS else text


def inert(row: Iterable[Any]) -> list[Any]:
    """The row's cells, each text among them made ``inert_text``; numbers unchanged."""
    return [inert_text(cell) if isinstance(cell, str) else cell for cell in row]
