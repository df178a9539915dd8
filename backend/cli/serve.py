"""``askloop serve``: serve the API and the pages, with a researcher token of its own unless one is set."""

from __future__ import annotations

import argparse
import errno
import gc
import hashlib
import hmac
import socket
import sys

from askloop.backend.cli import arguments
from askloop.backend.core.config import get_settings

GC_THRESHOLDS = (10_000, 10, 10)
"""The garbage collector's, for the server: a young collection once 10,000 objects are alive that the last one did not
see (Python's default is 700), so that a full one comes about 14 times less often. A full collection walks every object
the open connections hold (20,000 to 35,000 with 100 volunteers' sockets), 4 ms on an idle machine and 20 to 30 ms on
a busy one, while every request in flight waits; with the defaults one came every second or so in bursts of questions.
With 100 sockets and 20 episodes asking at once, on SQLite, three runs each: the ask's p99 was 37-60 ms with the
defaults and 25-36 ms with these."""


def add(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``askloop serve``, its options and its handler, to ``commands``."""
    serve = commands.add_parser("serve", help="serve the API and pages")
    serve.add_argument("--host", help="the address to listen on (default ASKLOOP_HOST, 127.0.0.1)")
    serve.add_argument("--port", type=arguments.seed, help="the port to listen on (default ASKLOOP_PORT, 8000)")
    serve.set_defaults(handler=serve_command)


def serve_command(args: argparse.Namespace) -> int:
    from askloop.backend.core.config import WeakTokenError, check_token_for_host, is_loopback, stored_token

    settings = get_settings()
    host, port = args.host or settings.host, args.port or settings.port
    try:
        listening = listen(host, port)
    except OSError as error:
        print(f"askloop serve: {unable_to_listen(host, port, error)}", file=sys.stderr)
        return 1
    made = False
    unset = "researcher_token" not in settings.model_fields_set or (not settings.researcher_token and is_loopback(host))
    if unset:  # none of the operator's: this server's own (beyond loopback an empty one is refused below)
        token, made = stored_token(settings.token_file)
        settings = settings.model_copy(update={"researcher_token": token})
    try:
        check_token_for_host(settings.researcher_token, host)
    except WeakTokenError as error:
        print(f"askloop serve: {error}", file=sys.stderr)
        listening.close()
        return 2

    import uvicorn

    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.core.migrate import upgrade_database
    from askloop.backend.core.read_deadlines import read_deadlines
    from askloop.backend.main import create_app
    from askloop.backend.services import invitations

    upgrade_database(settings.database_url)
    base = f"http://{host}:{port}"
    print(f"askloop serving on {base} (API docs at {base}/docs)", flush=True)
    if made:
        print(f"made a researcher token, kept in {settings.token_file} (owner-only)", flush=True)
    token = settings.researcher_token
    print(f"  play an episode:  {base}/?token={token}", flush=True)
    print(f"  review:           {base}/review (sign in with the researcher token)", flush=True)
    print(f"  the REST API:     curl -H 'Authorization: Bearer {token}' {base}/api/episodes", flush=True)
    if is_loopback(host):  # an invitation for trying the volunteer's page here; a study makes its own
        code = local_trials_code(settings.researcher_token)
        engine = make_engine(settings.database_url)
        with make_session_factory(engine)() as session:
            usable = invitations.for_local_trials(session, code)
        engine.dispose()
        if usable:
            print(f"  volunteer (local trials): {base}/volunteer?invite={code}", flush=True)
        else:
            print(
                "  volunteer (local trials): its invitation was revoked; make one with POST /api/invitations",
                flush=True,
            )
    app = create_app(settings)
    # What is loaded by now (some 250,000 objects: modules, routes, the worlds' data) lives as long as the process.
    # Frozen out of the garbage collector, it is not walked by each full collection, a pause of 100-200 ms for every
    # request in flight.
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)
    # uvloop (where it installs: not on Windows) and httptools, a C event loop and HTTP parser: less CPU per request
    # than asyncio and h11; the protocol with deadlines for reading a request's headers and body.
    # Without per-message compression: the messages are small, and compressing each cost more of the server's time than
    # anything else about a volunteer's socket.
    config = uvicorn.Config(
        app,
        host=host,
        port=port,
        log_level="warning",
        loop="auto",
        http=read_deadlines(settings.header_timeout_s, settings.body_timeout_s),
        ws_per_message_deflate=False,
    )
    uvicorn.Server(config).run(sockets=[listening])
    return 0


def local_trials_code(researcher_token: str) -> str:
    """The code of the loopback invitation: made from the researcher token, so that every start prints the same one
    (and a new token, a new one)."""
    return hmac.new(researcher_token.encode(), b"askloop local trials invitation", hashlib.sha256).hexdigest()[:24]


def listen(host: str, port: int) -> socket.socket:
    """A socket bound to ``host:port``, taken before anything is printed or stored, so that a port in use stops the
    start there; the server then serves on it (as uvicorn's own binding would, with ``SO_REUSEADDR``)."""
    listening = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
    listening.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        listening.bind((host.strip("[]"), port))
    except OSError:
        listening.close()
        raise
    return listening


def unable_to_listen(host: str, port: int, error: OSError) -> str:
    another = f"choose another port with ASKLOOP_PORT={port + 1} (or askloop serve --port {port + 1})"
    if error.errno == errno.EADDRINUSE:
        return f"port {port} on {host} is in use (is askloop already serving there?); {another}"
    return f"cannot listen on {host}:{port}: {error.strerror or error}; {another}, or another ASKLOOP_HOST"
