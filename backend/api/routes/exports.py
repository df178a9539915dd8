"""Exports for researchers: the rows the episode filters select, streamed as JSONL or CSV, and the ABA-FT records."""

from __future__ import annotations

import itertools
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import StreamingResponse

from askloop.backend.api.deps import errors
from askloop.backend.core.auth import ResearcherDep
from askloop.backend.schemas.filters import EpisodeFilters
from askloop.backend.services import exports

router = APIRouter(prefix="/api/review", tags=["review"])

STREAMED: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "The rows, one JSON object a line (jsonl) or CSV with a header line.",
        "content": {"application/x-ndjson": {}, "text/csv": {}},
    }
}


@router.get("/export", response_class=StreamingResponse, responses={**STREAMED, **errors(401, 422, 500)})
def export(
    request: Request,
    _researcher: ResearcherDep,
    filters: Annotated[EpisodeFilters, Query()],
    table: Annotated[exports.Table, Query(description="What to export; ``aba-ft``: the ABA-FT records (jsonl).")],
    format: Annotated[exports.Format, Query(description="``jsonl`` or ``csv``.")] = "jsonl",
) -> StreamingResponse:
    """Stream the rows of a table that belong to the episodes the filters select, in the order they were stored."""
    try:
        chunks = exports.export(request.app.state.engine, table, format, filters)
    except exports.ExportError as error:
        raise HTTPException(422, str(error)) from None
    first = next(chunks, b"")  # the query runs here: if it fails, the answer is an error, not an empty file
    name = f"askloop-{table}.{format}"
    headers = {"Content-Disposition": f'attachment; filename="{name}"'}
    return StreamingResponse(itertools.chain([first], chunks), media_type=exports.MEDIA_TYPES[format], headers=headers)
