"""Quotas per evaluator key: how many episodes it keeps live (arm episodes among them), how many it creates a minute,
how many runs it has at once and how many of their episodes wait. Each is the researcher's for the key, else the
server's setting (``ASKLOOP_QUOTA_<NAME>``); the researcher has none.

A request over a quota changes nothing and is a 429 naming the quota, with ``Retry-After``: the seconds until a live
episode goes idle or a minute's first episode leaves the minute, else ``WAIT_FOR_RUNS_S``. Each check reads the
database, so every server process counts the same, and holds the key until the transaction that stores what it
guards ends (``quota_store.hold_key``): requests at the same moment are counted one after another, and only one of
them takes the last place.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import timedelta
from typing import Any

from sqlalchemy.orm import Session

from askloop.backend.core.config import Settings
from askloop.backend.models import ApiKey, utcnow
from askloop.backend.schemas.access import KeyPublic, KeyQuotas
from askloop.backend.store import quotas as quota_store
from askloop.sim.errors import AskloopError

QUOTAS = tuple(KeyQuotas.model_fields)
WAIT_FOR_RUNS_S = 60
"""Retry-After for a quota of runs: a run takes its time, and nothing says when the next one ends."""
MINUTE = timedelta(minutes=1)


class QuotaExceededError(AskloopError, RuntimeError):
    """A request that would take an evaluator key beyond one of its quotas."""

    status = 429

    def __init__(self, quota: str, limit: int, holds: str, retry_after_s: float) -> None:
        self.quota, self.limit, self.retry_after_s = quota, limit, max(1, math.ceil(retry_after_s))
        super().__init__(
            f"this API key's quota {quota} is {limit}, and {holds}: nothing was done; try again in "
            f"{self.retry_after_s} s, or ask the researcher for a larger quota"
        )

    @property
    def public_details(self) -> dict[str, Any]:
        return {"quota": self.quota, "limit": self.limit}

    @property
    def public_headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)}


def server_quotas(settings: Settings) -> dict[str, int]:
    """The quotas of a key that has none of its own."""
    return {name: getattr(settings, f"quota_{name}") for name in QUOTAS}


def limits(own: Mapping[str, int] | None, settings: Settings) -> dict[str, int]:
    """A key's quotas: its own, else the server's."""
    return server_quotas(settings) | dict(own or {})


def key_public(row: ApiKey, settings: Settings) -> KeyPublic:
    """A key as the API shows it, with every quota as it stands."""
    return KeyPublic(
        id=row.id,
        name=row.name,
        created_at=row.created_at,
        revoked_at=row.revoked_at,
        quotas=limits(row.quotas, settings),
    )


def updated(own: Mapping[str, int] | None, change: KeyQuotas) -> dict[str, int]:
    """A key's own quotas with ``change``'s applied: each given replaces, each given as null goes."""
    quotas = dict(own or {})
    for name in change.model_fields_set:
        value = getattr(change, name)
        if value is None:
            quotas.pop(name, None)
        else:
            quotas[name] = value
    return quotas


LIVE = (
    "running with a turn in the last {0.idle_episode_s:g} s (an episode stops counting once it ends, or after that "
    "long without a turn)"
)


class KeyRevokedError(AskloopError, RuntimeError):
    status = 409

    def __init__(self, key_id: int) -> None:
        super().__init__(f"API key {key_id} is revoked: it has no quotas to set (create a new key)")


def set_key_quotas(session: Session, key_id: int, change: KeyQuotas) -> ApiKey | None:
    """Apply ``change`` to the key's own quotas (``updated``), committed; None if there is no such key, and
    ``KeyRevokedError`` if it is revoked."""
    key = session.get(ApiKey, key_id)
    if key is not None and key.revoked_at is not None:
        raise KeyRevokedError(key_id)
    return quota_store.set_key_quotas(session, key_id, updated(quota_store.key_quotas(session, key_id), change))


def check_new_episode(session: Session, settings: Settings, key_id: int | None, env: str, *, hold: bool = True) -> None:
    """Raise ``QuotaExceededError`` if the key may not create an episode of ``env`` now (never for the researcher).

    With ``hold``, call it in the transaction that stores the episode, just before; without, it is an early refusal
    (before a world is built for nothing), which a request at the same moment may pass and ``hold``'s check refuse.
    """
    if key_id is None:
        return
    if hold:
        quota_store.hold_key(session, key_id)
    limit = limits(quota_store.key_quotas(session, key_id), settings)
    now, idle = utcnow(), timedelta(seconds=settings.idle_episode_s)
    created = quota_store.episodes_created(session, key_id, now - MINUTE)
    live = quota_store.live_episodes(session, key_id, now - idle)
    counted = {
        "episodes_per_minute": (created, MINUTE, "episodes created in the last minute"),
        "live_episodes": ([moved for _, moved in live], idle, f"of its own episodes {LIVE}"),
    }
    if env == "arm":
        counted["live_arm_episodes"] = (
            [moved for world, moved in live if world == "arm"],
            idle,
            f"arm episodes {LIVE}",
        )
    for quota, (times, lasting, what) in counted.items():
        if len(times) >= limit[quota]:
            kept = sorted(times)[len(times) - limit[quota] :]  # the first of these to lapse makes room for one more
            wait = (kept[0] + lasting - now).total_seconds() if kept else lasting.total_seconds()
            raise QuotaExceededError(quota, limit[quota], f"it has {len(times)} {what.format(settings)}", wait)


def check_new_run(session: Session, settings: Settings, key_id: int | None, episodes: int) -> None:
    """Raise ``QuotaExceededError`` if the key may not start a run of ``episodes`` now (never for the researcher); call
    it in the transaction that stores the run, which holds the key until it ends."""
    if key_id is None:
        return
    quota_store.hold_key(session, key_id)
    limit = limits(quota_store.key_quotas(session, key_id), settings)
    runs = quota_store.runs_not_ended(session, key_id)
    if runs >= limit["runs_at_once"]:
        raise QuotaExceededError(
            "runs_at_once", limit["runs_at_once"], f"it has {runs} runs not ended", WAIT_FOR_RUNS_S
        )
    queued = quota_store.queued_run_items(session, key_id)
    if queued + episodes > limit["queued_run_items"]:
        holds = f"its runs have {queued} episodes waiting, and this run would add {episodes}"
        raise QuotaExceededError("queued_run_items", limit["queued_run_items"], holds, WAIT_FOR_RUNS_S)
