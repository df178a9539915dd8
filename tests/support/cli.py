"""The ``askloop`` command run in this process, against a SQLite database of the test's own."""

from __future__ import annotations

import pytest

from askloop.backend.cli import main
from tests.support.auth import RESEARCHER_TOKEN


def cli(tmp_path, monkeypatch, capsys, *argv: str) -> tuple[int, str, str]:
    """Run ``askloop *argv`` on ``tmp_path/cli.db``; its exit code, standard output and standard error."""
    monkeypatch.setenv("ASKLOOP_DATABASE_URL", f"sqlite:///{tmp_path / 'cli.db'}")
    from askloop.backend.core.config import get_settings

    get_settings.cache_clear()
    with pytest.raises(SystemExit) as exit_code:
        main(list(argv))
    get_settings.cache_clear()
    out, err = capsys.readouterr()
    return int(exit_code.value.code or 0), out, err


def agent_options(*options: str) -> list[str]:
    """``--agent-option`` before each of ``options`` (``key=value``)."""
    return [argument for option in options for argument in ("--agent-option", option)]


def on_server(base: str) -> list[str]:
    """The options that send a command to the server at ``base``, as the researcher."""
    return ["--server", base, "--token", RESEARCHER_TOKEN]
