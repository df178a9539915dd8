"""A whole study in the browser, with real parts: two ``askloop serve`` processes on one PostgreSQL database, a run of
``aba`` against the loopback OpenAI-protocol server answered by volunteers, played by ``askloop worker`` processes (one
killed with SIGKILL while an episode waits, another started), and three people on phones joining by one study
invitation with Prolific's parameters: a practice round that one of them fails, gold questions, one person closing
their tab mid-question. The run finishes, every question is answered exactly once, the two who passed see the
completion link, and the run's results group by answerer."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import httpx
import pytest
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError

from tests.support.auth import RESEARCHER_HEADERS
from tests.support.browser import ARTIFACTS, chromium_browser
from tests.support.llm import FAST as LLM_FAST
from tests.support.openai_stub import scripted_openai
from tests.support.people import (
    HOUSEHOLD,
    human_reply,
    one_episode_each_and_no_question_twice,
    pending,
    questions_in,
    rows,
    until,
)
from tests.support.postgres import empty_postgres
from tests.support.runs import expected_play, start_worker, stop_worker
from tests.support.serving import server_process
from tests.support.volunteer_page import FAST, QUESTION_SHOWN, WAITING_SHOWN, join_by

pytestmark = [pytest.mark.browser, pytest.mark.postgres, pytest.mark.slow]

ROOMS = [8, 13, 21, 23]  # two questions each, as the expert asker plays them
COMPLETION_URL = "https://app.prolific.com/submissions/complete?cc=C1A2B3C4"
SCREENED_OUT_URL = "https://app.prolific.com/submissions/complete?cc=SCREENED"
SERVING = {**FAST, "ASKLOOP_RUN_CONCURRENCY": "0"}  # the servers play no run: the workers do
WRONG = "<b>Somewhere</b> else."
GONE_MS = 2_000
"""How long answering waits for the question shown to take the answer (not for a question shown next)."""
FINISHED_SHOWN = "#finished:not([hidden])"
SCREENED_OUT_SHOWN = "#screened-out:not([hidden])"


@dataclass
class Person:
    """A volunteer's phone: the page, the server it talks to, their Prolific id, and what they answered."""

    name: str
    base: str
    prolific_pid: str
    page: Any = None
    volunteer_id: int = 0
    answered: list[tuple[str, int]] = field(default_factory=list)
    """Each answer given: ("practice" / "gold" / "question", the screening item's or question's id)."""
    frames: list[str] = field(default_factory=list)
    """What went over the page's sockets, in order, for the log a failure leaves in test-artifacts."""

    def open(self, page: Any) -> Any:
        """Use ``page`` from now on, its socket frames logged."""
        started = time.monotonic()

        def log(direction: str) -> Any:
            return lambda payload: self.frames.append(f"{time.monotonic() - started:8.3f} {direction} {payload}")

        def watch(socket: Any) -> None:
            self.frames.append(f"{time.monotonic() - started:8.3f} -- open {socket.url}")
            socket.on("framereceived", log("<<"))
            socket.on("framesent", log(">>"))
            socket.on("close", lambda _: self.frames.append(f"{time.monotonic() - started:8.3f} -- closed"))

        page.on("websocket", watch)
        self.page = page
        return page

    def link(self, invitation_link: str) -> str:
        return f"{invitation_link}&PROLIFIC_PID={self.prolific_pid}&STUDY_ID=study-1&SESSION_ID=session-{self.name}"


@pytest.fixture
def database(postgres_url: str) -> Iterator[str]:
    empty_postgres(postgres_url)  # a question another test left pending would be offered first
    yield postgres_url


def held(database: str, volunteer_id: int) -> tuple[str, int, str, str] | None:
    """What the volunteer holds now: (stage, id, the question, the right answer): their open screening question
    (practice or gold, with its known answer), or the run's question offered to them (with the human model's answer
    from the facts they are shown); None if nothing."""
    screening = rows(
        database,
        "SELECT stage, id, question, reference FROM screening_items WHERE volunteer_id = :v AND ended IS NULL",
        v=volunteer_id,
    )
    if screening:
        return tuple(screening[0])  # type: ignore[return-value]
    offered = rows(
        database,
        "SELECT q.id, q.text, q.briefing FROM offers o JOIN questions q ON q.id = o.question_id"
        " WHERE o.volunteer_id = :v AND o.ended IS NULL",
        v=volunteer_id,
    )
    if not offered:
        return None
    question_id, question, briefing = offered[0]
    return "question", question_id, question, human_reply({"question": question, "briefing": briefing})


def answer_shown(database: str, person: Person, right: bool = True) -> tuple[str, int] | None:
    """If the person's page shows the question they hold, answer it on the page (rightly, or with an answer that names
    no place), and wait until the server has taken it; what was answered. None if the page shows nothing they hold
    now, or the question goes away while they answer it (withdrawn, or the study ended): looked at again next round,
    so a question held but never shown fails the caller's wait."""
    if not person.page.is_visible(QUESTION_SHOWN):
        return None
    holding = held(database, person.volunteer_id)
    if holding is None or person.page.inner_text("#asked") != holding[2].removeprefix("ask:").strip():
        return None  # shown before the offer is stored, or the page not yet told of a change
    stage, held_id, _, reply = holding
    assert person.page.is_visible("#practice") == (stage == "practice")  # a gold question looks like a real one
    try:
        person.page.get_by_label("Your answer").fill(reply if right else WRONG, timeout=GONE_MS)
        person.page.get_by_role("button", name="Send answer").click(timeout=GONE_MS)
    except PlaywrightTimeoutError:  # hidden meanwhile
        return None
    until(lambda: (held(database, person.volunteer_id) or ("", 0))[:2] != (stage, held_id), what="the answer taken")
    person.answered.append((stage, held_id))
    return stage, held_id


def join(browser: Any, database: str, person: Person, invitation_link: str) -> None:
    join_by(browser, person.base, person.link(invitation_link), person.name, opened=person.open)
    until(lambda: volunteer_id_of(database, person.prolific_pid), what=f"{person.name} joined")
    person.volunteer_id = volunteer_id_of(database, person.prolific_pid)


def volunteer_id_of(database: str, prolific_pid: str) -> int:
    found = [
        v for v, ids in rows(database, "SELECT id, external_ids FROM volunteers") if ids["PROLIFIC_PID"] == prolific_pid
    ]
    return found[0] if found else 0


def practice(database: str, person: Person, right: bool) -> None:
    """The person answers the practice round's two questions, each once it is shown."""
    for number in (1, 2):
        person.page.wait_for_function(
            f"document.getElementById('practice').textContent.startsWith('Practice question {number} of 2')"
        )
        until(lambda: answer_shown(database, person, right), what=f"{person.name}'s practice question {number}")


def test_a_whole_study_in_the_browser_across_two_servers_and_a_killed_worker(database: str) -> None:
    turns = 0
    with (
        scripted_openai() as model,
        server_process(database, settings=SERVING) as (first, _),
        server_process(database, settings=SERVING) as (second, _),
        chromium_browser() as browser,
    ):
        for room in ROOMS:
            observation, played, _ = expected_play("aba", HOUSEHOLD, room)
            model.follow_episode(observation, played)
            turns += len(played)
        questions = sum(questions_in(room) for room in ROOMS)
        agent = {"name": "aba", "base_url": model.base_url, "model": "m", **LLM_FAST, "timeout": 30.0}
        api = httpx.Client(headers=RESEARCHER_HEADERS, timeout=30)
        started = api.post(
            f"{first}/api/runs", json={**HOUSEHOLD, "agent": agent, "answerer": "volunteer", "rooms": ROOMS}
        )
        assert started.status_code == 202, started.text
        run_id = started.json()["id"]
        study = {
            "runs": [run_id],
            "max_uses": 3,
            "questions_per_volunteer": questions,  # either could answer them all
            "practice": {"questions": 2, "pass": 1.0},
            "gold_rate": 0.4,
            "completion_url": COMPLETION_URL,
            "screened_out_url": SCREENED_OUT_URL,
        }
        made = api.post(f"{second}/api/invitations", json=study)
        assert made.status_code == 201, made.text
        link = made.json()["link"]
        ada = Person("ada", first, "5f1e2d3c4b5a69788796a5b1")
        bea = Person("bea", second, "5f1e2d3c4b5a69788796a5b2")
        cid = Person("cid", second, "5f1e2d3c4b5a69788796a5b3")
        with logged_on_failure([ada, bea, cid]):
            worker = start_worker(database, concurrency=2, lease_s=2.0)
            try:
                for person in (ada, bea, cid):
                    join(browser, database, person, link)
                practice(database, cid, right=False)
                cid.page.wait_for_selector(SCREENED_OUT_SHOWN)
                screened_out = cid.page.get_by_role("link", name="Return to the study")
                assert screened_out.get_attribute("href") == SCREENED_OUT_URL
                for person in (ada, bea):
                    practice(database, person, right=True)

                passed = [ada, bea]
                closed_tab: tuple[Person, int] | None = None  # who closed their tab, and the question they held
                killed = False
                deadline = time.monotonic() + 300  # a loaded machine is slow: this waits for a stall, not for speed
                while api.get(f"{first}/api/runs/{run_id}").json()["status"] != "done":
                    assert time.monotonic() < deadline, stalled(database, [ada, bea])
                    if closed_tab is None:
                        holder = next(
                            (p for p in passed if (held(database, p.volunteer_id) or ("",))[0] == "question"), None
                        )
                        if holder is not None and holder.page.is_visible(QUESTION_SHOWN):
                            closed_tab = holder, held(database, holder.volunteer_id)[1]  # type: ignore[index]
                            holder.page.close()  # mid-question: it goes to the other
                            passed = [p for p in passed if p is not holder]
                    elif is_answered(database, closed_tab[1]) and len(passed) == 1:
                        person = closed_tab[0]  # back later, on the same phone: the same volunteer
                        person.open(person.page.context.new_page())
                        person.page.goto(f"{person.base}/volunteer")
                        person.page.wait_for_selector(f"{WAITING_SHOWN}, {QUESTION_SHOWN}")
                        passed.append(person)
                    if (
                        not killed
                        and len(passed) == 2
                        and answered_in_run(database, run_id) >= 3
                        and pending(database, run_id)
                    ):
                        worker.send_signal(signal.SIGKILL)  # while an episode waits for its answer
                        worker.wait()
                        killed = True
                        worker = start_worker(database, concurrency=2, lease_s=2.0)
                    for person in passed:
                        answer_shown(database, person)
                    time.sleep(0.05)
            finally:
                stop_worker(worker)
            assert killed and closed_tab is not None

            for person in passed:  # the two who passed are done, and shown the study's completion link
                person.page.wait_for_selector(FINISHED_SHOWN, timeout=20_000)
                assert person.page.get_by_role("link", name="Finish").get_attribute("href") == COMPLETION_URL
            ARTIFACTS.mkdir(exist_ok=True)
            ada.page.screenshot(path=str(ARTIFACTS / "study-finished.png"), full_page=True)
            assert cid.page.is_visible(SCREENED_OUT_SHOWN) and cid.page.is_hidden("#question")

            volunteers = api.get(f"{first}/api/review/volunteers").json()
            assert sorted(v["external_ids"]["PROLIFIC_PID"] for v in volunteers) == [
                ada.prolific_pid,
                bea.prolific_pid,
                cid.prolific_pid,
            ]
            assert {v["external_ids"]["SESSION_ID"] for v in volunteers} == {
                "session-ada",
                "session-bea",
                "session-cid",
            }
            results = api.get(f"{second}/api/runs/{run_id}/results")
            assert results.status_code == 200, results.text
            tables = results.json()["tables"]
            assert [(row["answerer"], row["all"]["mean"]) for row in tables["success"]] == [("volunteer", 100.0)]
            assert [row["by_actor"] for row in tables["questions"]] == [{"volunteer": questions}]
            asked_the_model = len(model.requests)

    assert one_episode_each_and_no_question_twice(database, run_id) == ["won"] * len(ROOMS)
    answers = rows(
        database,
        "SELECT q.id, count(a.id) FROM questions q LEFT JOIN answers a ON a.question_id = q.id GROUP BY q.id",
    )
    assert len(answers) == questions and all(count == 1 for _, count in answers), answers
    offers = rows(database, "SELECT question_id, volunteer_id, ended FROM offers ORDER BY id")
    assert sorted(question for question, _, ended in offers if ended == "answered") == sorted(q for q, _ in answers)
    person, question_id = closed_tab
    assert [(v, ended) for q, v, ended in offers if q == question_id] == [
        (person.volunteer_id, "disconnected"),
        (next(p for p in (ada, bea) if p is not person).volunteer_id, "answered"),
    ]
    assert cid.volunteer_id not in {volunteer for _, volunteer, _ in offers}  # screened out: offered nothing
    golds = rows(database, "SELECT volunteer_id, ended FROM screening_items WHERE stage = 'gold'")
    assert golds and {volunteer for volunteer, _ in golds} <= {ada.volunteer_id, bea.volunteer_id}, golds
    withdrawn = [volunteer for volunteer, ended in golds if ended == "withdrawn"]  # drawn with a last answer
    assert all(ended in ("answered", "withdrawn") for _, ended in golds) and len(set(withdrawn)) == len(withdrawn)
    assert turns <= asked_the_model <= turns + 2  # stored turns are replayed, not asked again (but those in flight)


def stalled(database: str, people: list[Person]) -> str:
    """Why the study did not finish, as the failure says it (CI keeps no test-artifacts): what each person holds beside
    what their page shows, and the last frames their page's socket got."""
    lines = ["the study did not finish in 300 s"]
    for person in people:
        shown = "(closed)" if person.page.is_closed() else None
        if shown is None and person.page.is_visible(QUESTION_SHOWN):
            shown = person.page.inner_text("#asked")
        lines.append(f"{person.name} holds {held(database, person.volunteer_id)}; their page shows {shown!r}")
        lines += [f"  {frame[:200]}" for frame in person.frames[-4:]]
    return "\n".join(lines)


@contextmanager
def logged_on_failure(people: list[Person]) -> Iterator[None]:
    """A failure leaves each page's socket frames in test-artifacts: the order of what each page was told."""
    try:
        yield
    except BaseException:
        ARTIFACTS.mkdir(exist_ok=True)
        for person in people:
            (ARTIFACTS / f"study-sockets-{person.name}.log").write_text("\n".join(person.frames) + "\n")
        raise


def answered_in_run(database: str, run_id: str) -> int:
    query = (
        "SELECT count(*) FROM questions q JOIN episodes e ON e.id = q.episode_id"
        " WHERE e.run_id = :run AND q.status = 'answered'"
    )
    return rows(database, query, run=run_id)[0][0]


def is_answered(database: str, question_id: int) -> bool:
    return rows(database, "SELECT status FROM questions WHERE id = :q", q=question_id)[0][0] == "answered"
