"""Screening volunteers by their invitation, as crowdsourcing studies screen and check their workers.

* A practice round: a volunteer who joins by an invitation with ``practice`` first answers that many questions built
  from seeded rooms (``screening_questions``), each scored on the spot against the human model's answer. The share
  answered right (to two decimals: 0.67 is two of three) at or above ``pass`` admits them; below it, they are thanked,
  sent to the invitation's screened-out link if it has one, and offered nothing.
* Gold questions: each time a volunteer of an invitation with ``gold_rate`` answers, a seeded draw says whether the
  next question they are given is a gold one (with a known answer) rather than a real one. It comes as a real
  question does; its answer is scored and reaches no agent. Below ``pause_below`` after ``MIN_GOLD`` gold answers, the
  volunteer is paused, with the reason stored for the researcher.

Everything is seeded by the invitation, the volunteer and the question's number: the same invitation and volunteer
are given the same questions. While a volunteer is in their practice round, or answers a screening question, no
real question is offered to them (``store.screening.UNOFFERABLE``). A skipped screening question counts as wrong.
"""

from __future__ import annotations

import base64
import hashlib
import random
from dataclasses import dataclass, field
from datetime import timedelta

from sqlalchemy.orm import Session

from askloop.backend.models import utcnow
from askloop.backend.models.screening import InvitationScreening, ScreeningItem
from askloop.backend.services.questions import QuestionDesk
from askloop.backend.services.screening_questions import build_question, is_right
from askloop.backend.services.volunteer_messages import (
    Admitted,
    AnswerSent,
    AnswerStored,
    PageSent,
    Practice,
    QuestionOffered,
    Refused,
    ScreenedOut,
    ServerMessage,
    Skipped,
    SkipSent,
)
from askloop.backend.store import offers as offer_store
from askloop.backend.store import open_world as open_store
from askloop.backend.store import screening as screening_store
from askloop.backend.store import volunteers as volunteer_store
from askloop.backend.store.screening import Standing

MIN_GOLD = 5
"""Gold answers a volunteer gives before their gold accuracy may pause them."""
SHOWN_LEASE = timedelta(hours=1)
"""The lease a screening question is shown with (it has none: it stays the volunteer's)."""


def configure(
    session: Session,
    invitation_id: int,
    *,
    practice: tuple[int, float] | None,
    gold_rate: float,
    pause_below: float | None,
) -> None:
    """Store how an invitation screens its volunteers (committed); nothing if it does not."""
    if practice is None and not gold_rate:
        return
    questions, passing = practice or (0, 0.0)
    screening_store.add_settings(
        session,
        InvitationScreening(
            invitation_id=invitation_id,
            practice_questions=questions,
            practice_pass=passing,
            gold_rate=gold_rate,
            pause_below=pause_below,
        ),
    )


def settings(session: Session, invitation_ids: list[int]) -> dict[int, dict[str, object]]:
    """The screening fields of these invitations, as ``InvitationPublic`` shows them (those that screen)."""
    return {
        invitation_id: {
            "practice": (
                {"questions": row.practice_questions, "pass": row.practice_pass} if row.practice_questions else None
            ),
            "gold_rate": row.gold_rate,
            "pause_below": row.pause_below,
        }
        for invitation_id, row in screening_store.settings_of(session, invitation_ids).items()
    }


def draws_gold(invitation_id: int, volunteer_id: int, number: int, rate: float) -> bool:
    """Whether the volunteer's draw ``number`` gives them a gold question next."""
    return random.Random(f"askloop-gold-draw/{invitation_id}/{volunteer_id}/{number}").random() < rate


def question_seed(invitation_id: int, volunteer_id: int, stage: str, number: int) -> str:
    return f"askloop-screening/{invitation_id}/{volunteer_id}/{stage}/{number}"


def shown_answered(session: Session, volunteer_id: int) -> int:
    """The count of answers a volunteer's page shows: delivered answers and gold ones, told apart nowhere."""
    golds = screening_store.gold_figures(session, [volunteer_id])[volunteer_id].answered
    return volunteer_store.answered_count(session, volunteer_id) + golds


def gold_accuracy(session: Session, volunteer_ids: list[int]) -> dict[int, float | None]:
    """Each volunteer's share of gold answers that agree with the known answer; None until they gave one."""
    figures = screening_store.gold_figures(session, volunteer_ids)
    return {v: figures[v].correct / figures[v].answered if figures[v].answered else None for v in volunteer_ids}


# -- one volunteer's socket -----------------------------------------------------------------------


def _question_message(item: ScreeningItem) -> QuestionOffered:
    """A screening question as a real question is sent: the same message, with an episode id of the same form."""
    digest = hashlib.sha256(f"askloop-screening-item/{item.id}/{item.seed}".encode()).digest()
    episode_id = base64.urlsafe_b64encode(digest[:12]).decode()
    return QuestionOffered(
        question_id=item.id,
        episode_id="A" + episode_id[1:] if episode_id.startswith("-") else episode_id,
        task=item.task,
        dialogue=item.dialogue,
        first_observation="",
        question=item.question,
        briefing=item.briefing,
        lease_until=(item.offered_at + SHOWN_LEASE).isoformat(),
        lease_s=(item.offered_at + SHOWN_LEASE - utcnow()).total_seconds(),
        kind="question",
        open_world=False,
        view=None,
    )


def screening_item(invitation_id: int, volunteer_id: int, stage: str, number: int) -> ScreeningItem:
    """The volunteer's question ``number`` of this stage, built from its seed (not yet stored)."""
    built = build_question(question_seed(invitation_id, volunteer_id, stage, number))
    return ScreeningItem(
        volunteer_id=volunteer_id,
        stage=stage,
        number=number,
        env=built.env,
        seed=built.seed,
        task=built.task,
        dialogue=built.dialogue,
        question=built.question,
        briefing=built.briefing,
        reference=built.reference,
    )


def _give(session: Session, standing: Standing, stage: str) -> list[ServerMessage]:
    """Give the volunteer their next question of this stage; its messages."""
    number = len(screening_store.items(session, standing.volunteer_id, stage))
    item = screening_store.add_item(
        session, screening_item(standing.invitation_id, standing.volunteer_id, stage, number)
    )
    if item is None:
        return []
    practice = [Practice(number=number + 1, of=standing.settings.practice_questions)] if stage == "practice" else []
    return [*practice, _question_message(item)]


def _resend(standing: Standing, item: ScreeningItem) -> list[ServerMessage]:
    practice = [Practice(number=item.number + 1, of=standing.settings.practice_questions)]
    return [*(practice if item.stage == "practice" else []), _question_message(item)]


def _maybe_gold(session: Session, standing: Standing) -> list[ServerMessage]:
    """Draw whether the volunteer, free now, is given a gold question next; its messages if so."""
    if not standing.settings.gold_rate or standing.paused or open_store.held_episode(session, standing.volunteer_id):
        return []
    number = screening_store.take_draw(session, standing.volunteer_id)
    if not draws_gold(standing.invitation_id, standing.volunteer_id, number, standing.settings.gold_rate):
        return []
    return _give(session, standing, "gold")


def opening(session: Session, volunteer_id: int) -> tuple[Standing | None, list[ServerMessage]]:
    """A screened volunteer's standing as their socket opens, and what is sent to them (committed): their open
    screening question again, the next practice question, their screening out, or a first gold question."""
    standing = screening_store.standing(session, volunteer_id)
    messages = _opening_messages(session, standing) if standing is not None else []
    session.commit()
    return standing, messages


def _opening_messages(session: Session, standing: Standing) -> list[ServerMessage]:
    if standing.open_item is not None:
        return _resend(standing, standing.open_item)
    if standing.settings.practice_questions and standing.practice is None:
        return _give(session, standing, "practice")
    if standing.practice == "failed":
        return [_practice_over(session, standing)]
    if standing.gold_draws == 0 and offer_store.held_offer(session, standing.volunteer_id) is None:
        return _maybe_gold(session, standing)
    return []


def _practice_over(session: Session, standing: Standing) -> Admitted | ScreenedOut:
    answers = screening_store.items(session, standing.volunteer_id, "practice")
    right, of = sum(bool(item.correct) for item in answers), standing.settings.practice_questions
    if round(right / of, 2) >= standing.settings.practice_pass:
        return Admitted(right=right, of=of)
    return ScreenedOut(right=right, of=of, url=screening_store.screened_out_url(session, standing.invitation_id))


def answer(session: Session, volunteer_id: int, question_id: int, text: str | None) -> list[ServerMessage] | None:
    """The volunteer's answer (None: a skip) to their open screening question ``question_id``, scored and stored,
    and what is sent to them after it; None if that is not their open screening question.

    One transaction, so that no other desk sees them free between their answer and what it gives them next (their
    admission and a gold question, say) and offers them a real question meanwhile."""
    replies = _answered(session, volunteer_id, question_id, text)
    session.commit()
    return replies


def _answered(session: Session, volunteer_id: int, question_id: int, text: str | None) -> list[ServerMessage] | None:
    standing = screening_store.standing(session, volunteer_id)
    item = standing.open_item if standing is not None else None
    if standing is None or item is None or item.id != question_id:
        return None
    right = text is not None and is_right(item.env, item.question, item.briefing, text)
    ended = screening_store.end_item(
        session, item.id, answer=text or "", correct=right, ended="answered" if text else "skipped"
    )
    if not ended:
        return None
    reply: ServerMessage = (
        AnswerStored(question_id=item.id, late=False, answered=shown_answered(session, volunteer_id))
        if text is not None
        else Skipped(question_id=item.id, skipped=True)
    )
    if item.stage == "practice":
        return [reply, *_after_practice(session, standing, item)]
    _pause_if_careless(session, standing)
    standing = screening_store.standing(session, volunteer_id) or standing
    return [reply, *_maybe_gold(session, standing)]


def _after_practice(session: Session, standing: Standing, item: ScreeningItem) -> list[ServerMessage]:
    if item.number + 1 < standing.settings.practice_questions:
        return _give(session, standing, "practice")
    over = _practice_over(session, standing)
    screening_store.set_practice(session, standing.volunteer_id, "passed" if isinstance(over, Admitted) else "failed")
    return [over, *(_maybe_gold(session, standing) if isinstance(over, Admitted) else [])]


def _pause_if_careless(session: Session, standing: Standing) -> None:
    below = standing.settings.pause_below
    figures = screening_store.gold_figures(session, [standing.volunteer_id])[standing.volunteer_id]
    if below is None or standing.paused or figures.answered < MIN_GOLD:
        return
    accuracy = figures.correct / figures.answered
    if accuracy < below:
        reason = (
            f"paused automatically: gold accuracy {figures.correct}/{figures.answered} ({accuracy:.0%}) "
            f"is below the invitation's {below:.0%}"
        )
        screening_store.pause(session, standing.volunteer_id, reason)


def draw_ahead(session: Session, volunteer_id: int, question_id: int) -> list[ServerMessage]:
    """Before the volunteer's answer to the real question they hold is delivered: whether a gold question comes next
    (given now, so that no real question is offered to them meanwhile); its messages, to send after the answer's."""
    standing = screening_store.standing(session, volunteer_id)
    if standing is None or standing.open_item is not None or standing.practice == "failed":
        return []
    if offer_store.held_offer(session, volunteer_id, question_id) is None:
        return []
    messages = _maybe_gold(session, standing)
    session.commit()
    return messages


@dataclass
class ScreeningGate:
    """One volunteer's socket through their invitation's screening; does nothing for those it does not screen."""

    desk: QuestionDesk
    volunteer_id: int
    screened: bool = False
    _ahead: list[ServerMessage] = field(default_factory=list)

    async def opening(self) -> list[ServerMessage]:
        """What to send once the socket is welcomed; drawn before the volunteer is connected, so that no real question
        is offered to them before their first gold one."""
        standing, messages = await self.desk.in_session(opening, self.volunteer_id)
        self.screened = standing is not None
        return messages

    async def take(self, message: PageSent | Refused) -> list[ServerMessage] | None:
        """The replies to an answer or a skip of the volunteer's screening question; None for any other message."""
        if not self.screened or not isinstance(message, AnswerSent | SkipSent):
            return None
        text = message.text.strip() if isinstance(message, AnswerSent) else None
        if text == "":
            return None  # the desk refuses it
        replies: list[ServerMessage] | None = await self.desk.in_session(
            answer, self.volunteer_id, message.question_id, text
        )
        if replies is not None:
            self.desk.poke()  # they may be free for a real question now
        return replies

    async def answering(self, question_id: int) -> None:
        """Before a real answer is taken: draw whether a gold question comes next."""
        if self.screened:
            self._ahead = await self.desk.in_session(draw_ahead, self.volunteer_id, question_id)

    async def after(self, reply: AnswerStored | Refused) -> list[ServerMessage]:
        """The real answer's reply (its count as the page shows it), then the gold question drawn before it."""
        ahead, self._ahead = self._ahead, []
        if self.screened and isinstance(reply, AnswerStored):
            reply.answered = await self.desk.in_session(shown_answered, self.volunteer_id)
        return [reply, *ahead]
