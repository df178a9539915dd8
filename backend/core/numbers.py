"""Numbers in request bodies, read as JSON Schema reads them and no more loosely."""

from __future__ import annotations

from typing import Annotated

from pydantic import BeforeValidator, Strict


def _integral(value: object) -> object:
    # JSON has one kind of number: 7.0 is the integer 7, as the OpenAPI document (JSON Schema) says.
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


JsonInt = Annotated[int, BeforeValidator(_integral), Strict()]
"""An integer in a JSON body: ``7`` or ``7.0``; never ``7.5``, ``"7"`` or ``true``."""
