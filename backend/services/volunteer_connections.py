"""The volunteers' connections to this process: a socket registered with its welcome, what its volunteer held given back,
and its leaving recorded (their leases and holds lapse after the grace time unless they come back)."""

from __future__ import annotations

from sqlalchemy.orm import Session

from askloop.backend.models import utcnow
from askloop.backend.services.notifier import DESK
from askloop.backend.services.question_routing import Connected, Push, QuestionRouting, VolunteerLink, send_or_log
from askloop.backend.services.volunteer_messages import (
    QuestionOffered,
    Replaced,
    StillHolding,
    Welcome,
    Withdrawn,
)
from askloop.backend.store import episodes as episode_store
from askloop.backend.store import invitations as invitation_store
from askloop.backend.store import offers as offer_store
from askloop.backend.store import open_world as open_store
from askloop.backend.store import questions as question_store
from askloop.backend.store import volunteers as volunteer_store


class VolunteerConnections(QuestionRouting):
    """The sockets of the volunteers connected to this process."""

    async def connect(
        self,
        volunteer_id: int,
        anonymous_id: str,
        link: VolunteerLink,
        welcome: Welcome,
        showing: int | None = None,
    ) -> Connected:
        """Register a volunteer's socket and send ``welcome`` on it; they get back the question they held, if still theirs,
        and the question their page is ``showing`` from before is withdrawn if it is not.

        The volunteer is among those questions may go to from the moment ``welcome`` is sent.
        """
        connection_id = await self.in_session(volunteer_store.open_connection, volunteer_id, self.notifier.server_key)
        if self.shared:  # someone coming back from a process that died: those who do not, have left
            await self.in_session(self._leave_gone)
        connected = Connected(volunteer_id, anonymous_id, connection_id, link)
        self._told_finished.discard(volunteer_id)  # the next round tells this page, if their part in a study is over
        invited, quota = await self.in_session(invitation_store.quota_of, volunteer_id)
        if invited:
            self._invited[volunteer_id] = quota
        previous = self._links.get(volunteer_id)
        self._opening[connection_id] = set()
        self._links[volunteer_id] = connected
        try:
            await link.send(welcome.wire())  # first on the socket: anything pushed to the new link waits for it
            if previous is not None:  # the same session opened again (another tab): the older page is told
                await send_or_log(previous, Replaced())
            held = await self.in_session(self._held_again, volunteer_id)
            # a question a round offered them meanwhile is read as held, but was sent already
            if held is not None and held.question_id not in self._opening[connection_id]:
                await self._push([(volunteer_id, held)])
            if showing is not None and (held is None or held.question_id != showing):
                await self._push([(volunteer_id, Withdrawn(question_id=showing, reason="not_yours"))])
            if (holding := await self.in_session(self._holding_again, volunteer_id)) is not None:
                await self._push([(volunteer_id, holding)])
        except Exception:  # the socket closed before its welcome: nothing may be offered to it
            await self.disconnect(connected)
            raise
        finally:
            del self._opening[connection_id]
        self.poke()
        self.notifier.publish(DESK)
        return connected

    def _held_again(self, session: Session, volunteer_id: int) -> QuestionOffered | None:
        offer = offer_store.held_offer(session, volunteer_id)
        if offer is None or offer.expires_at(self.grace) <= utcnow():
            return None
        question = question_store.read_question(session, offer.question_id)
        if question is None or question.status != "pending":
            return None
        offer_store.came_back(session, offer.id)
        briefs = question_store.episode_briefs(session, {question.episode_id})
        return self._question_message(question, offer, briefs[question.episode_id])

    async def disconnect(self, connected: Connected) -> None:
        async with self._presence:
            if self._links.get(connected.volunteer_id) is connected:
                del self._links[connected.volunteer_id]
                self._told_finished.discard(connected.volunteer_id)
                self._invited.pop(connected.volunteer_id, None)
                await self.in_session(self._left, connected)
            else:  # replaced by a newer connection of the same session, which holds the lease now
                await self.in_session(volunteer_store.close_connection_only, connected.connection_id)
        self.poke()
        self.notifier.publish(DESK)

    @staticmethod
    def _left(session: Session, connected: Connected) -> None:
        """One call (a closing socket's task may be cancelled at its next await): the leases' and holds' grace starts."""
        volunteer_store.close_connection(session, connected.connection_id, connected.volunteer_id)
        open_store.leave_holds(session, connected.volunteer_id)

    def _holding_again(self, session: Session, volunteer_id: int) -> StillHolding | None:
        """Back within the grace time, the holder of an open episode keeps it (and is told so)."""
        episode_row_id = open_store.held_episode(session, volunteer_id)
        if episode_row_id is None:
            return None
        open_store.return_to_holds(session, volunteer_id)
        heading = episode_store.episode_heading(session, episode_row_id)
        return StillHolding(episode_id=heading.public_id, task=heading.task or "")

    async def tell(self, pushes: list[Push]) -> None:
        """Send these messages to the volunteers connected here (those elsewhere are not told), and route again: the
        volunteers may be free."""
        await self._push(pushes)
        self.poke()

    async def withdraw(self, ended: list[tuple[int, int]]) -> None:
        """Offers ended outside a round (an invitation revoked), each ``(volunteer id, question id)``: their holders
        connected here are told, and the questions go to others, here and in the other processes."""
        self._tell_others = self._tell_others or bool(ended)
        await self.tell(
            [
                (volunteer_id, Withdrawn(question_id=question_id, reason="revoked"))
                for volunteer_id, question_id in ended
            ]
        )
