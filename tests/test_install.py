"""An installed copy starts: the wheel, installed into a fresh virtual environment, serves from another directory.

Then the OpenAI Agents SDK (import name ``agents``) goes into the same environment, and both still work.
The dependencies come from PyPI through pip's cache, pinned by requirements.lock as ``make install`` pins them.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.support.auth import RESEARCHER_HEADERS
from tests.support.serving import ROOT, running_server

pytestmark = pytest.mark.install

NOT_IN_THE_WHEEL = shutil.ignore_patterns(
    ".*", "build", "*.egg-info", "test-artifacts", "__pycache__", "*.db*", "tests", "node_modules"
)
LOCK = ROOT / "requirements.lock"


def run(*command: str | Path, cwd: Path, env: dict[str, str], timeout: float = 600) -> str:
    done = subprocess.run([str(c) for c in command], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{command}: {done.stdout[-3000:]}{done.stderr[-3000:]}"
    return done.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, str]]]:
    """A fresh venv (no system site-packages) with the wheel built from a copy of this checkout; its bin and env."""
    root = tmp_path_factory.mktemp("install")
    source = root / "source"
    shutil.copytree(ROOT, source, ignore=NOT_IN_THE_WHEEL)
    env = {key: value for key, value in os.environ.items() if not key.startswith(("ASKLOOP_", "PYTHON", "VIRTUAL_ENV"))}
    run(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", root / "dist", source, cwd=root, env=env)
    (wheel,) = (root / "dist").glob("askloop-*.whl")
    run(sys.executable, "-m", "venv", root / "venv", cwd=root, env=env)
    bin_dir = root / "venv" / "bin"
    run(bin_dir / "python", "-m", "pip", "install", "-q", "--no-compile", "-c", LOCK, wheel, cwd=root, env=env)
    yield bin_dir, {**env, "PATH": f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"}


def play_a_turn(base: str) -> None:
    page = httpx.get(f"{base}/")
    assert page.status_code == 200 and "<title>askloop</title>" in page.text
    for script in ("play.js", "common.js"):  # the page's module and the one it imports
        assert httpx.get(f"{base}/{script}").status_code == 200, script
    docs = httpx.get(f"{base}/docs")
    assert docs.status_code == 200 and "/docs-assets/swagger-ui-bundle.js" in docs.text
    assert httpx.get(f"{base}/docs-assets/swagger-ui-bundle.js").status_code == 200
    created = httpx.post(f"{base}/api/episodes", json={"env": "alfworld", "seed": 3}, headers=RESEARCHER_HEADERS)
    assert created.status_code == 201, created.text
    episode = created.json()
    turn = httpx.post(f"{base}/api/episodes/{episode['id']}/steps", json={"text": "look"}, headers=RESEARCHER_HEADERS)
    assert turn.status_code == 200 and turn.json()["index"] == 0
    stored = httpx.get(f"{base}/api/episodes/{episode['id']}", headers=RESEARCHER_HEADERS).json()
    assert [(t["text"], t["reply"]) for t in stored["turns"]] == [("look", turn.json()["observation"])]


def serve_and_play(bin_dir: Path, env: dict[str, str], directory: Path) -> None:
    """``askloop serve`` from ``directory``, with the default database (``askloop.db`` there, migrated at start)."""
    directory.mkdir()
    with running_server(None, command=[str(bin_dir / "askloop"), "serve"], cwd=directory, env=env) as base:
        play_a_turn(base)
    assert (directory / "askloop.db").exists()


WHERE_AND_TYPED = """
from importlib.resources import files
import askloop.backend
PACKAGES = ("backend", "sim", "agents")
print(askloop.backend.__file__, *(files(f"askloop.{name}").joinpath("py.typed").is_file() for name in PACKAGES))
"""


def test_the_installed_wheel_serves_the_pages_and_a_turn_from_another_directory(
    installed: tuple[Path, dict[str, str]], tmp_path: Path
) -> None:
    bin_dir, env = installed
    where = run(bin_dir / "python", "-c", WHERE_AND_TYPED, cwd=tmp_path, env=env).split()
    assert "site-packages" in where[0] and str(ROOT) not in where[0]
    assert where[1:] == ["True", "True", "True"]
    serve_and_play(bin_dir, env, tmp_path / "served")


def test_finetune_without_the_train_extra_names_the_extra(
    installed: tuple[Path, dict[str, str]], tmp_path: Path
) -> None:
    bin_dir, env = installed
    record = {"input": "You are in the middle of a room.", "question": "Have you ever seen the mug?", "answer": "no"}
    (tmp_path / "d_qa.jsonl").write_text(json.dumps(record) + "\n")
    (tmp_path / "d_pi.jsonl").write_text("")
    argv = ("finetune", "--base", "tiny", "--data", tmp_path, "--out", tmp_path / "out")
    refused = subprocess.run(
        [bin_dir / "askloop", *map(str, argv)], env=env, capture_output=True, text=True, timeout=120
    )
    assert refused.returncode == 2 and not (tmp_path / "out").exists()
    assert refused.stderr == (
        "askloop finetune: torch is not installed: it comes with the train extra, pip install 'askloop[train]'\n"
    )


def test_the_openai_agents_sdk_installs_beside_it(installed: tuple[Path, dict[str, str]], tmp_path: Path) -> None:
    bin_dir, env = installed
    run(
        bin_dir / "python",
        "-m",
        "pip",
        "install",
        "-q",
        "--no-compile",
        "-c",
        LOCK,
        "openai-agents",
        cwd=tmp_path,
        env=env,
    )
    sdk = run(
        bin_dir / "python",
        "-c",
        "import agents; print(agents.Agent.__module__, agents.Runner.__name__)",
        cwd=tmp_path,
        env=env,
    )
    assert sdk.split() == ["agents.agent", "Runner"]
    evaluation = ("eval", "--agent", "expert-asker", "--episodes", "3", "--seed", "5", "--quiet")
    (tmp_path / "checkout").mkdir()
    expected = run(sys.executable, "-m", "askloop.backend", *evaluation, cwd=tmp_path / "checkout", env=env)
    report = run(bin_dir / "askloop", *evaluation, cwd=tmp_path, env=env)
    summary, stored = report.splitlines()
    assert summary.startswith("expert-asker on alfworld: success ") and summary == expected.splitlines()[0]
    ids = r"[\w-]{16}, [\w-]{16}, [\w-]{16}"  # public ids are url-safe: letters, digits, '-' and '_'
    run_id = r"(?P<run>[0-9a-f]{16})"  # a local eval is a run too
    assert re.fullmatch(
        rf"stored as episodes {ids} \(GET /api/episodes/\{{id\}}\), run {run_id} \(askloop report (?P=run)\)", stored
    )
    serve_and_play(bin_dir, env, tmp_path / "served")
