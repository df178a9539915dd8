"""What a volunteer reads to answer a question: the world's privileged facts as text (never shown to the agent)."""

from __future__ import annotations

from typing import Any


def briefing(info: dict[str, Any]) -> str:
    """The privileged facts of a world's ``info`` as a person would read them."""
    privileged = info.get("privileged") or {}
    if "paragraph" in privileged:  # the household world
        lines = [str(privileged["paragraph"])]
        wanted = privileged.get("wanted") or []
        if wanted:
            lines.append(f"You are looking for {' and '.join(wanted)}.")
        return "\n".join(lines)
    lines = []
    for base in privileged.get("bases", []):
        lines.append(f"Base {base['number']} ({base['body']}) wants a {base['color']} block.")
    if "target" in privileged:
        x, y = privileged["target_xy"]
        lines.append(
            f"The block the person wants is {privileged['target']}, at x={x}, y={y} "
            f"(number {privileged['target_rank']} from the left)."
        )
    return "\n".join(lines) or "No hidden facts in this world."
