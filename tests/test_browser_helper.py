"""Without Chromium a page test is skipped on a developer's machine and fails under CI."""

from __future__ import annotations

import pytest

from tests.support import browser


@pytest.mark.parametrize(("ci", "outcome"), [("true", pytest.fail.Exception), (None, pytest.skip.Exception)])
def test_a_missing_chromium_fails_under_ci(monkeypatch: pytest.MonkeyPatch, ci: str | None, outcome: type) -> None:
    monkeypatch.setattr(browser, "CHROMIUM", "/nonexistent/chromium")
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    with pytest.raises(outcome, match="/nonexistent/chromium is not installed"), browser.chromium_page():
        pass
