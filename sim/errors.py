"""askloop's one error tree: every error it raises on purpose is an ``AskloopError``.

An error carries how a server answers it: ``status``, an HTTP status, and ``public_message``,
what the caller is told. The default is 500 with a message that tells nothing, so an error
nobody expected to reach a caller reveals no internals. The tree is rooted in the lowest layer
so that the worlds' and the agents' errors are under it too; ``sim/`` itself never reads
``status``. Each error also keeps the built-in exception it has always been (``ValueError``,
``LookupError``, ...), so ``except ValueError`` still catches it.
"""

from __future__ import annotations

from typing import Any, ClassVar

INTERNAL = "internal error; the request was not applied"


class AskloopError(Exception):
    """The base of every error askloop raises on purpose."""

    status: ClassVar[int] = 500

    @property
    def public_message(self) -> str:
        """What the caller is told: the error's own message, unless it is a server fault."""
        return str(self) if self.status < 500 or self.status == 502 else INTERNAL

    @property
    def public_details(self) -> dict[str, Any]:
        """Fields the error response carries beside its message."""
        return {}

    @property
    def public_headers(self) -> dict[str, str]:
        """Headers the error response carries (a 429's ``Retry-After``)."""
        return {}
