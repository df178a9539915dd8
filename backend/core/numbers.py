"""Numbers in request bodies, read as JSON Schema reads them and no more loosely: ``JsonInt`` (defined with the
endpoint spec, whose integers are read the same way)."""

from askloop.agents.endpoint import JsonInt

__all__ = ["JsonInt"]
