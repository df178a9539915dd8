"""What is stored of an episode beside its world: model calls, photos, questions, and its events as they are stored.

The routes read these through here; the SQL is in ``store``.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy.orm import Session

from askloop.backend.models import LLMCall
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import open_world as open_store
from askloop.backend.store import questions as question_store
from askloop.backend.store.open_world import StoredPhoto


def public_id_of(session: Session, episode_row_id: int) -> str | None:
    return episode_store.public_id_of(session, episode_row_id)


def llm_calls_of_turn(session: Session, episode_row_id: int, index: int) -> list[LLMCall] | None:
    """The model calls behind turn ``index``, in order; None if the episode has no such turn."""
    return episode_store.read_llm_calls(session, episode_row_id, index)


def turns_with_llm_calls(session: Session, episode_row_id: int) -> list[int]:
    """The indices of the episode's stored turns that have model calls stored, in order."""
    return episode_store.turns_with_llm_calls(session, episode_row_id)


def photos_of_turn(session: Session, episode_row_id: int, index: int) -> list[StoredPhoto]:
    """The photos sent with the observation of turn ``index`` (-1: the first observation), oldest first."""
    return open_store.photos_of_turn(session, episode_row_id, index)


def photo_indexes(session: Session, episode_row_id: int) -> list[int]:
    """The turns of an episode that have a photo (-1: the first observation), in order."""
    return open_store.photo_indexes(session, episode_row_id)


def pending_question_id(session: Session, episode_row_id: int) -> int | None:
    """The question the episode waits for the answer to, if any."""
    return question_store.pending_question_id(session, episode_row_id)


def question_owner(session: Session, question_id: int) -> tuple[bool, int | None]:
    """Whether the question exists, and the evaluator key that owns its episode."""
    return question_store.question_owner(session, question_id)


def events_since(session: Session, episode_row_id: int, after: int) -> tuple[bool, list[dict[str, Any]]]:
    """Whether the episode exists, and its turns after index ``after`` and its pending question, as events.

    An open episode's first observation (index -1) is an ``observation`` event; its end, a ``finished`` event."""
    state = episode_store.episode_state(session, episode_row_id)
    if state is None:
        return False, []
    status, outcome = state
    turns = episode_store.turns_after(session, episode_row_id, after)
    questions = {q.index: q for q in question_store.questions_after(session, episode_row_id, after)}
    events: list[dict[str, Any]] = []
    look = questions.get(-1)
    if look is not None and look.status == "answered":
        del questions[-1]
        seen = look.result or {}
        events.append(
            {
                "type": "observation",
                "index": -1,
                "question_id": look.id,
                "observation": seen.get("observation"),
                "photo": seen.get("photo"),
            }
        )
    for turn in turns:
        asked = questions.pop(turn.index, None)
        if asked is not None:
            events.append({"type": "answer", "question_id": asked.id, "index": turn.index, "actor": turn.actor})
        events.append(
            {
                "type": "turn",
                "index": turn.index,
                "kind": turn.kind,
                "text": turn.text,
                "reply": turn.reply,
                "actor": turn.actor,
                "volunteer": turn.volunteer,
                "reward": turn.reward,
                "question_id": asked.id if asked else None,
            }
        )
    for pending in questions.values():
        events.append(
            {
                "type": "question",
                "question_id": pending.id,
                "index": pending.index,
                "text": pending.text,
                "kind": pending.kind,
            }
        )
    if status == "finished":
        events.append({"type": "finished", "outcome": outcome})
    return True, events
