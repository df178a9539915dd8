"""axe-core (pinned in package-lock.json, installed by ``npm ci``) run in a Playwright page: the serious and critical
violations of WCAG 2.1 AA it finds, and how the focused element is outlined."""

from __future__ import annotations

from typing import Any

import pytest

from tests.support.serving import ROOT

AXE = ROOT / "node_modules" / "axe-core" / "axe.min.js"
WCAG_21_AA = ["wcag2a", "wcag2aa", "wcag21a", "wcag21aa"]
SERIOUS = ("serious", "critical")

# axe checks the page's own document only: the embedded 3D views are viser's client, which askloop serves as it is.
RUN_AXE = """(tags) => axe.run(document, {runOnly: {type: 'tag', values: tags}, iframes: false}).then((result) =>
    result.violations.map((v) => ({id: v.id, impact: v.impact, help: v.help,
                                   targets: v.nodes.map((node) => node.target.join(' '))})))"""

FOCUS_RING = """() => {
    const style = getComputedStyle(document.activeElement);
    return {outline: `${style.outlineStyle} ${style.outlineWidth}`, boxShadow: style.boxShadow};
}"""


def serious_violations(page: Any) -> list[dict[str, Any]]:
    """The serious and critical violations of WCAG 2.1 AA that axe-core finds on the page as it is now, each with its
    rule's ``id``, ``impact``, ``help`` and the ``targets`` (CSS selectors) that break it. The page's context needs
    ``bypass_csp=True``: axe is injected as an inline script."""
    if not AXE.exists():
        pytest.fail(f"{AXE} is missing: `npm ci` installs it (make test does)")
    if not page.evaluate("typeof window.axe !== 'undefined'"):
        page.add_script_tag(path=str(AXE))
    found: list[dict[str, Any]] = page.evaluate(RUN_AXE, WCAG_21_AA)
    return [violation for violation in found if violation["impact"] in SERIOUS]


def described(violations: list[dict[str, Any]]) -> str:
    """The violations one a line: rule, impact, what it asks, and where."""
    return "\n".join(f"{v['id']} ({v['impact']}): {v['help']} at {', '.join(v['targets'])}" for v in violations)


def focus_is_outlined(page: Any) -> bool:
    """Whether the focused element is drawn with an outline or a box shadow."""
    ring = page.evaluate(FOCUS_RING)
    outlined = not ring["outline"].startswith("none") and not ring["outline"].endswith(" 0px")
    return outlined or ring["boxShadow"] != "none"
