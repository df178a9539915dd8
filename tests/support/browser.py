"""Playwright driving Debian's Chromium (no browser download), for the page tests."""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


@contextmanager
def chromium_browser() -> Iterator:
    """Headless Chromium (each ``new_context()`` is a separate person). Without Chromium the test is skipped, saying
    why, but fails under CI."""
    if not shutil.which(CHROMIUM):
        missing = f"{CHROMIUM} is not installed (make test installs Debian's chromium)"
        if os.environ.get("CI") == "true":
            pytest.fail(missing)
        pytest.skip(missing)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=CHROMIUM,
            args=["--no-sandbox", "--disable-gpu", "--disable-background-networking"],
        )
        try:
            yield browser
        finally:
            browser.close()


@contextmanager
def chromium_page() -> Iterator:
    """A fresh page in headless Chromium (skipped or failed like ``chromium_browser`` without Chromium), without the
    pages' Content-Security-Policy, which would hide an escaping mistake and stops Playwright's own waiting scripts
    (``tests/test_page_security_browser.py`` runs the pages under it)."""
    with chromium_browser() as browser:
        yield browser.new_page(bypass_csp=True)
