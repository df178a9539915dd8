"""One error tree: every error askloop raises on purpose is an ``AskloopError``, answered by one handler."""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest
from fastapi.testclient import TestClient

import askloop.agents
import askloop.backend
import askloop.sim
from askloop.backend.services.episode_errors import QuestionPendingError
from askloop.sim.errors import INTERNAL, AskloopError

SIGNALS = {"askloop.backend.services.run_worker.ItemStopped", "askloop.backend.services.live_worlds.StaleWorld"}
"""Exceptions that stop a loop from inside and never leave it: signals, not errors."""


def defined_exceptions() -> list[type[BaseException]]:
    found = []
    for package in (askloop.sim, askloop.agents, askloop.backend):
        for module_info in pkgutil.walk_packages(package.__path__, f"{package.__name__}."):
            if module_info.name.endswith(".__main__"):
                continue
            module = importlib.import_module(module_info.name)
            for name, value in vars(module).items():
                if (
                    inspect.isclass(value)
                    and issubclass(value, BaseException)
                    and value.__module__ == module.__name__
                    and not name.startswith("_")
                ):
                    found.append(value)
    return found


def test_every_public_exception_is_under_askloop_error() -> None:
    exceptions = defined_exceptions()
    assert len(exceptions) >= 26
    outside = [
        f"{error.__module__}.{error.__qualname__}"
        for error in exceptions
        if not issubclass(error, AskloopError) and f"{error.__module__}.{error.__qualname__}" not in SIGNALS
    ]
    assert outside == []


def test_an_error_keeps_the_builtin_it_was() -> None:
    from askloop.backend.schemas.worlds import InvalidWorldError
    from askloop.sim.household.layout import LayoutError

    assert issubclass(InvalidWorldError, ValueError) and InvalidWorldError.status == 422
    assert issubclass(LayoutError, ValueError)


@pytest.mark.parametrize(
    ("status", "told"),
    [(404, "no such thing"), (502, "the endpoint failed"), (500, INTERNAL)],
)
def test_the_public_message_tells_a_server_fault_nothing(status: int, told: str) -> None:
    class Probe(AskloopError):
        pass

    Probe.status = status
    message = "no such thing" if status == 404 else "the endpoint failed" if status == 502 else "a secret path /srv/x"
    assert Probe(message).public_message == told


def test_one_handler_answers_each_error_with_its_status_message_and_details(client: TestClient) -> None:
    missing = client.get("/api/episodes/no-such-episode")
    assert missing.status_code == 404
    assert missing.json() == {"detail": "episode no-such-episode does not exist", "errors": []}
    assert QuestionPendingError(7).public_details == {"question_id": 7}
