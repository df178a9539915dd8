"""Liveness."""

from fastapi import APIRouter, Depends

from askloop.backend.api.deps import errors, no_unknown_query_parameters

router = APIRouter(tags=["health"], dependencies=[Depends(no_unknown_query_parameters)])


@router.get("/api/health", responses=errors(422, 500))
def health() -> dict[str, str]:
    """Liveness check."""
    return {"status": "ok"}
