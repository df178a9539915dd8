"""Run the real ``askloop serve`` in a subprocess on a free loopback port, for end-to-end tests, or the app under
uvicorn in a thread of the test's own process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from fastapi import FastAPI

from askloop.backend.core.config import Settings
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.main import create_app
from tests.support.auth import RESEARCHER_TOKEN

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_until_served(
    url: str, process: subprocess.Popen[Any], within_s: float, output: Callable[[], str], poll_s: float = 0.1
) -> None:
    """Wait until ``url`` answers 200. If ``process`` stops first, or ``within_s`` passes, it is killed and a
    RuntimeError says so with its ``output``."""
    deadline = time.monotonic() + within_s
    while True:
        try:
            if httpx.get(url, timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()  # before its output is read to the end, which a live process never gives
            process.wait()
            raise RuntimeError(f"{process.args!r} did not serve {url} within {within_s} s: {output()}")
        time.sleep(poll_s)


@contextmanager
def server_process(
    database_url: str | None,
    port: int | None = None,
    *,
    command: list[str] | None = None,
    cwd: Path = ROOT,
    env: dict[str, str] | None = None,
    settings: dict[str, str] | None = None,
) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    """Start the server (``command``, by default this checkout's, with extra ``ASKLOOP_*`` ``settings``), wait until it
    answers, yield its base URL and its process, stop it.

    ``database_url`` None leaves the server its default (``askloop.db`` in ``cwd``).
    """
    port = port or free_port()
    env = {
        **(os.environ if env is None else env),
        "ASKLOOP_PORT": str(port),
        "ASKLOOP_HOST": "127.0.0.1",
        "ASKLOOP_RESEARCHER_TOKEN": RESEARCHER_TOKEN,
        **(settings or {}),
    }
    if database_url is not None:
        env["ASKLOOP_DATABASE_URL"] = database_url
    process = subprocess.Popen(
        command or [sys.executable, "-m", "askloop.backend", "serve"],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        # a loaded machine (CI, parallel work) starts it slowly
        wait_until_served(f"{base}/api/health", process, 60, lambda: process.stdout.read() if process.stdout else "")
        yield base, process
    finally:
        process.terminate()
        process.wait(timeout=15)


@contextmanager
def serving_in_a_thread(database_url: str, **settings: Any) -> Iterator[str]:
    """The app served by uvicorn on a free loopback port, in this process (quicker to start than ``askloop serve``),
    with these ``settings`` besides its database."""
    with app_in_a_thread(database_url, **settings) as (base, _app):
        yield base


@contextmanager
def app_in_a_thread(database_url: str, **settings: Any) -> Iterator[tuple[str, FastAPI]]:
    """``serving_in_a_thread``, yielding the app too (its run worker and engine, for a bench to look at)."""
    upgrade_database(database_url)
    app = create_app(Settings(database_url=database_url, **settings))
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60  # a loaded machine starts it slowly
    while not server.started:
        assert thread.is_alive(), "uvicorn stopped before it served (its log says why)"
        assert time.monotonic() < deadline, f"uvicorn did not start serving on port {port} in 60 s"
        time.sleep(0.02)
    try:
        yield f"http://127.0.0.1:{port}", app
    finally:
        server.should_exit = True
        thread.join(20)
        app.state.engine.dispose()


@contextmanager
def running_server(database_url: str | None, port: int | None = None, **options: Any) -> Iterator[str]:
    """``server_process``, for callers that need only its base URL."""
    with server_process(database_url, port, **options) as (base, _process):
        yield base
