"""The manual in docs/ builds strictly (every link, anchor and snippet found), holds what it includes, and reads
offline."""

from __future__ import annotations

import html
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOADED = re.compile(r'<(?:script|img|iframe|source|audio|video)\b[^>]*\bsrc="([^"]*)"|<link\b[^>]*\bhref="([^"]*)"')
CSS_URL = re.compile(r"""@import\s+["']([^"']+)|url\(\s*["']?([^"')]+)""")
OUTSIDE = re.compile(r"(?:[a-z]+:)?//")


def text_of(page: str) -> str:
    """A built page's text, without its tags (code blocks are split into highlighted spans)."""
    return html.unescape(re.sub(r"<[^>]+>", "", page))


def test_the_site_builds_includes_its_snippets_and_loads_nothing_from_another_host(tmp_path: Path) -> None:
    build = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path)]
    quiet = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}  # the theme's notice of its end of life
    run = subprocess.run(build, cwd=ROOT, capture_output=True, text=True, env=quiet)
    assert run.returncode == 0, run.stderr
    pages = {page.relative_to(tmp_path).as_posix(): page.read_text() for page in tmp_path.rglob("*.html")}
    sheets = [sheet.read_text() for sheet in tmp_path.rglob("*.css")]
    loaded = [url for text in pages.values() for match in LOADED.finditer(text) for url in match.groups() if url]
    loaded += [url for sheet in sheets for match in CSS_URL.finditer(sheet) for url in match.groups() if url]
    assert [url for url in loaded if OUTSIDE.match(url)] == []
    assert 'href="getting-started.html"' in pages["index.html"], "pages link to page.html: the files read offline"

    readme = (ROOT / "README.md").read_text()
    episode = re.search(r"\[start:rest-episode\] -->\n```sh\n(.*?)```", readme, re.DOTALL)[1]
    getting_started = text_of(pages["getting-started.html"])
    assert all(line in getting_started for line in episode.splitlines()), "the README's episode, as it is"
    figures = (ROOT / "bench" / "README.md").read_text()
    benchmarks = text_of(pages["benchmarks.html"])
    assert all(heading.removeprefix("## ") in benchmarks for heading in re.findall(r"^## .+", figures, re.MULTILINE))
