"""The errors of taking an episode's turns and answering its questions."""

from __future__ import annotations

from typing import Any, Self

from askloop.sim.errors import AskloopError


class EpisodeNotFoundError(AskloopError, LookupError):
    """No episode has the public id asked for (``named``), or the row an id was resolved to is gone."""

    status = 404

    def __init__(self, message: str = "no such episode") -> None:
        super().__init__(message)

    @classmethod
    def named(cls, episode_id: str) -> Self:
        return cls(f"episode {episode_id} does not exist")


class AnswererFailedError(AskloopError, RuntimeError):
    """The LLM human model's endpoint failed for good (after the client's retries): nothing was stored.

    Its message says nothing of how the endpoint failed (no connection error, address or status), which would tell
    the caller about hosts it cannot reach itself; the server's log has it."""

    status = 502

    def __init__(self) -> None:
        super().__init__(
            "the LLM human model's endpoint failed, so the turn was not stored; send it again (the server's log says "
            "why)"
        )


class EpisodeFinishedError(AskloopError, RuntimeError):
    status = 409

    def __init__(self, outcome: str | None) -> None:
        super().__init__(f"the episode is finished ({outcome}); start a new episode")


class QuestionPendingError(AskloopError, RuntimeError):
    status = 409

    def __init__(self, question_id: int) -> None:
        super().__init__(
            f"the episode is waiting for the answer to question {question_id} "
            f"(GET /api/questions/{question_id}); its next step comes after that"
        )
        self.question_id = question_id

    @property
    def public_details(self) -> dict[str, Any]:
        return {"question_id": self.question_id}


def unreachable(episode_row_id: int) -> RuntimeError:
    """Rebuilt from its stored turns, the episode's world is still not where the turn was taken."""
    return RuntimeError(f"episode {episode_row_id}: its stored turns do not lead to this turn")
