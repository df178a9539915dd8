"""Numbers in request bodies, read as JSON Schema reads them and no more loosely: ``JsonInt`` (defined with the
endpoint spec, whose integers are read the same way).

A bounded one is ``Annotated[int, Field(ge=0, le=9), *INTEGRAL]``: the bounds come before ``JsonInt``'s validator,
so that the OpenAPI document writes them as JSON Schema's ``minimum`` and ``maximum``. Bounds after it (on an
optional ``JsonInt``, or in ``Annotated[JsonInt, Field(ge=0)]``) pydantic can only write under their own names,
``ge`` and ``le``, which JSON Schema tools ignore.
"""

from typing import get_args

from askloop.agents.endpoint import JsonInt

INTEGRAL = get_args(JsonInt)[1:]
"""What makes an ``int`` a ``JsonInt``: its validator and strictness, to follow a field's bounds."""

__all__ = ["INTEGRAL", "JsonInt"]
