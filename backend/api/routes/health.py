"""Liveness."""

from fastapi import APIRouter

from askloop.backend.api.deps import errors

router = APIRouter(tags=["health"])


@router.get("/api/health", responses=errors(422, 500))
def health() -> dict[str, str]:
    """Liveness check."""
    return {"status": "ok"}
