"""The tests' own waits on a volunteer's socket end: a server that never sends fails the test, saying what it waited
for, instead of hanging the suite."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from tests.support.people import answer
from tests.support.volunteers import connected, join


def test_answer_fails_saying_which_question_it_waited_for_when_none_comes(client: TestClient) -> None:
    with connected(client, join(client)) as socket:
        started = time.monotonic()
        with pytest.raises(pytest.fail.Exception, match=r"nothing in 1 s; the test waited for question 1 of 2"):
            answer(socket, 2, within=1.0)
        assert time.monotonic() - started < 10
