"""The volunteers' socket protocol, defined once: every message the server sends to the volunteer page, and every one
the page sends back (``frontend/volunteer.js``).

Each message is a pydantic model told apart by its ``type``; ``ServerMessage`` and ``PageMessage`` are the
discriminated unions. The server builds what it sends here (``wire()`` is the JSON on the socket) and parses what the
page sends with ``read_page_message``.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    Field,
    SerializerFunctionWrapHandler,
    StrictBool,
    StrictInt,
    StrictStr,
    TypeAdapter,
    ValidationError,
    model_serializer,
)

from askloop.backend.schemas.volunteers import MAX_ID

QuestionRef = Annotated[StrictInt, Field(ge=1, le=MAX_ID)]


class _Sent(BaseModel):
    def wire(self) -> dict[str, Any]:
        """The message as it goes on the socket."""
        return self.model_dump(mode="json")


# -- from the server to the page ---------------------------------------------------------------


class Welcome(_Sent):
    """The first message on a volunteer's socket: who they are, and how many of their answers were delivered."""

    type: Literal["welcome"] = "welcome"
    anonymous_id: str
    display_name: str | None
    answered: int
    reconnect_s: float
    """How long a question or an open episode they hold stays theirs once their connection is lost."""
    waiting: int
    """How many questions of their study (of any study, for a volunteer joined without one) wait for an answer now."""
    average_s: float | None
    """How long a delivered answer to those questions took on average (None before the first)."""
    queue_refresh_s: float
    """How often the page, while it waits, asks for those two figures again (``QueueAsked``)."""


class Queue(_Sent):
    """The waiting screen's figures now, as the welcome gave them: the reply to ``QueueAsked``."""

    type: Literal["queue"] = "queue"
    waiting: int
    average_s: float | None


class QuestionOffered(_Sent):
    """A question (or, in the open world, a look or a step to carry out) offered to the volunteer, theirs until
    ``lease_until``."""

    type: Literal["question"] = "question"
    question_id: int
    episode_id: str
    task: str
    dialogue: list[dict[str, str]]
    first_observation: str
    """What the agent was first told (in the open world: the first look, a volunteer's)."""
    question: str
    briefing: str
    lease_until: str
    """ISO 8601, as ``datetime.isoformat`` writes it."""
    lease_s: float
    """The seconds left on the lease when this was sent: the page counts down from it, whatever its clock says."""
    kind: str
    open_world: bool
    view: str | None
    """The 3D view its holder may open while they hold it (the arm's), if it has one."""


WithdrawnReason = Literal["time_up", "away", "model", "not_yours", "revoked", "cancelled"]
"""Why a question was withdrawn: its lease ran out (``time_up``) or its holder was away past the grace time
(``away``), the human model answered it past the episode's timeout (``model``), it was not the page's any more when it
reconnected (``not_yours``), the volunteer's invitation was revoked (``revoked``), or its run was cancelled
(``cancelled``)."""


class Withdrawn(_Sent):
    """The question is no longer the volunteer's, and why."""

    type: Literal["withdrawn"] = "withdrawn"
    question_id: int
    reason: WithdrawnReason


class StillHolding(_Sent):
    """Back within the grace time, the volunteer still holds their open episode."""

    type: Literal["holding"] = "holding"
    episode_id: str
    task: str


class Released(_Sent):
    """The volunteer was away past the grace time: their open episode went to someone else."""

    type: Literal["released"] = "released"
    episode_id: str | None


class Ended(_Sent):
    """The volunteer's open episode is over, with its outcome."""

    type: Literal["ended"] = "ended"
    episode_id: str | None
    outcome: str | None


class AnswerStored(_Sent):
    """The volunteer's answer is stored: delivered, or ``late`` (the question was not theirs any more)."""

    type: Literal["answered"] = "answered"
    question_id: int
    late: bool
    answered: int
    """How many of their answers were delivered, this one included."""
    episode_over: str | None = None
    """The open episode's id, when this was its last step (absent otherwise)."""

    @model_serializer(mode="wrap")
    def _over_only_when_over(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        message: dict[str, Any] = handler(self)
        if message["episode_over"] is None:
            del message["episode_over"]
        return message


class Skipped(_Sent):
    type: Literal["skipped"] = "skipped"
    question_id: int
    skipped: bool
    """False if the question was not the volunteer's to skip."""


class Replaced(_Sent):
    """The same session opened the socket again (another tab): this page is no longer the one questions go to."""

    type: Literal["replaced"] = "replaced"


class Finished(_Sent):
    """The volunteer's part in their study is over: they answered their quota, or the study ended (its runs ended, or
    its invitation expired or was revoked). Nothing more is offered to them; the page shows the Finish link."""

    type: Literal["finished"] = "finished"
    reason: Literal["quota", "ended"]
    completion_url: str | None
    """Where the Finish link goes (a participant pool's completion code), if the invitation has one."""


class Practice(_Sent):
    """The next question is practice (``number`` of ``of``, from 1): it is scored on the spot and reaches no agent."""

    type: Literal["practice"] = "practice"
    number: int
    of: int


class Admitted(_Sent):
    """The volunteer passed the practice round: real questions come next."""

    type: Literal["admitted"] = "admitted"
    right: int
    of: int


class ScreenedOut(_Sent):
    """The volunteer did not pass the practice round: thanked, sent to ``url`` if the invitation has one, and offered
    nothing more."""

    type: Literal["screened_out"] = "screened_out"
    right: int
    of: int
    url: str | None


class Refused(_Sent):
    """What the volunteer sent was refused; nothing of it was stored unless ``detail`` says so."""

    type: Literal["error"] = "error"
    detail: str


ServerMessage = Annotated[
    Welcome
    | Queue
    | QuestionOffered
    | Withdrawn
    | StillHolding
    | Released
    | Ended
    | AnswerStored
    | Skipped
    | Replaced
    | Finished
    | Practice
    | Admitted
    | ScreenedOut
    | Refused,
    Field(discriminator="type"),
]


# -- from the page to the server ---------------------------------------------------------------


def _question_or_none(showing: Any) -> Any:
    """A page's ``showing`` that is no question id is taken as none: the page just shows nothing to withdraw."""
    return showing if isinstance(showing, int) and not isinstance(showing, bool) else None


class Hello(BaseModel):
    """The page's first message: the volunteer's session secret, and the question it shows from before it
    reconnected."""

    type: Literal["hello"] = "hello"
    session: StrictStr
    showing: Annotated[int | None, BeforeValidator(_question_or_none)] = None


class AnswerSent(BaseModel):
    """The volunteer's answer to the question they hold (in the open world: what they see)."""

    type: Literal["answer"]
    question_id: QuestionRef
    text: StrictStr


class SkipSent(BaseModel):
    type: Literal["skip"]
    question_id: QuestionRef


class QueueAsked(BaseModel):
    """The waiting page asks for its figures again."""

    type: Literal["queue"]


class EndSent(BaseModel):
    """The holder of an open episode ends it, saying whether the task was done."""

    type: Literal["end"]
    episode_id: StrictStr
    done: StrictBool


PageSent = AnswerSent | SkipSent | EndSent | QueueAsked
"""A message of the page, after its hello."""
PageMessage = Annotated[PageSent, Field(discriminator="type")]
_PAGE_MESSAGE: TypeAdapter[PageSent] = TypeAdapter(PageMessage)
_QUESTION_REF: TypeAdapter[int] = TypeAdapter(QuestionRef)


def read_page_message(message: Any) -> PageSent | Refused:
    """The page's message (decoded JSON), or why it is refused."""
    try:
        return _PAGE_MESSAGE.validate_python(message)
    except ValidationError:
        pass
    fields = message if isinstance(message, dict) else {}
    if fields.get("type") == "end":
        return Refused(detail='an end is {"type": "end", "episode_id": str, "done": bool}')
    try:
        _QUESTION_REF.validate_python(fields.get("question_id"))
    except ValidationError:
        return Refused(detail='messages are {"type": "answer"|"skip", "question_id": int, ...}')
    return Refused(detail='type must be "answer" (with a text) or "skip"')


def read_hello(message: Any) -> Hello | None:
    """The page's first message, or None if it names no session."""
    try:
        return Hello.model_validate(message)
    except ValidationError:
        return None
