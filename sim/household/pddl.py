"""Reading PDDL: the s-expressions of a problem file and its sections (objects, init, goal).

Pure standard library; ``alfworld_import`` builds a room from what this reads.
"""

from __future__ import annotations

import re
from typing import TypeAlias, TypedDict, TypeGuard

SExpr: TypeAlias = str | list["SExpr"]
"""A PDDL s-expression: a lowercase atom, or a list of s-expressions."""


class Problem(TypedDict):
    """A PDDL problem's sections, as :func:`parse_problem` reads them."""

    objects: dict[str, str]  # name -> type
    init: list[tuple[str, ...]]  # (pred, args...)
    goal: SExpr


def _tokens(text: str) -> list[str]:
    text = re.sub(r";[^\n]*", " ", text)
    return re.findall(r"\(|\)|[^\s()]+", text)


def parse_sexpr(text: str) -> SExpr:
    """Parse one PDDL s-expression into nested lists of lowercase atoms."""
    toks = _tokens(text)
    if not toks:
        raise ValueError("empty PDDL problem")
    pos = 0

    def read() -> SExpr:
        nonlocal pos
        if pos >= len(toks):
            raise ValueError("PDDL problem: unbalanced parentheses (unexpected end)")
        tok = toks[pos]
        pos += 1
        if tok == "(":
            out: list[SExpr] = []
            while True:
                if pos >= len(toks):
                    raise ValueError("PDDL problem: unbalanced parentheses (missing ')')")
                if toks[pos] == ")":
                    pos += 1
                    return out
                out.append(read())
        if tok == ")":
            raise ValueError("PDDL problem: unexpected ')'")
        return tok.lower()

    tree = read()
    if pos != len(toks):
        raise ValueError("PDDL problem: text after the closing parenthesis")
    return tree


def parse_problem(text: str) -> Problem:
    """The objects, the facts of :init and the goal of a PDDL problem."""
    if not isinstance(text, str):
        raise ValueError("pddl_problem must be a string")
    tree = parse_sexpr(text)
    if not (isinstance(tree, list) and tree and tree[0] == "define"):
        raise ValueError("PDDL problem must start with (define ...)")
    sections = {s[0]: s[1:] for s in tree[1:] if isinstance(s, list) and s and isinstance(s[0], str)}
    for key in (":objects", ":init", ":goal"):
        if key not in sections:
            raise ValueError(f"PDDL problem has no {key} section")
    objects: dict[str, str] = {}
    pending: list[str] = []
    items = sections[":objects"]
    i = 0
    while i < len(items):
        tok = items[i]
        if not isinstance(tok, str):
            raise ValueError(f"bad :objects entry {tok!r}")
        if tok == "-":
            kind = items[i + 1] if i + 1 < len(items) else None
            if not isinstance(kind, str) or not pending:
                raise ValueError("bad typed list in :objects")
            for name in pending:
                objects[name] = kind
            pending = []
            i += 2
            continue
        pending.append(tok)
        i += 1
    for name in pending:
        objects[name] = "object"
    init: list[tuple[str, ...]] = []
    for fact in sections[":init"]:
        if is_numeric_fact(fact):  # ALFRED's planner writes them; alfworld 0.4.2 ignores them
            continue
        if not (is_atom_list(fact) and fact):
            raise ValueError(f"unsupported :init fact {fact!r}")
        if fact[0] in ("=", "not"):
            continue
        init.append(tuple(fact))
    goal = sections[":goal"]
    if len(goal) != 1:
        raise ValueError("bad :goal section")
    return {"objects": objects, "init": init, "goal": goal[0]}


_NUMBER = re.compile(r"-?\d+(?:\.\d+)?")


def is_atom_list(expr: SExpr) -> TypeGuard[list[str]]:
    """A list of atoms only, such as an atomic formula ``(pred arg ...)``."""
    return isinstance(expr, list) and all(isinstance(a, str) for a in expr)


def is_numeric_fact(fact: SExpr) -> bool:
    """``(= (function arg ...) number)``, as in ``(= (distance loc_a loc_b) 7)``."""
    return (
        isinstance(fact, list)
        and len(fact) == 3
        and fact[0] == "="
        and is_atom_list(fact[1])
        and bool(fact[1])
        and isinstance(fact[2], str)
        and _NUMBER.fullmatch(fact[2]) is not None
    )
