"""Page tokens (AIP-158): opaque to callers, checked when they come back.

A token is URL-safe base64 of a small JSON object: the position the next page
starts from and a fingerprint of what was listed (the journal or the store that
issued it).  A token that does not decode, or comes from another journal, is
INVALID_ARGUMENT naming it; nothing a caller sends costs more than reading one
page.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
from dataclasses import dataclass

from loom._exceptions import ValidationError

#: A page when the caller does not say; the most a page holds.
DEFAULT_PAGE_SIZE = 100
MAX_PAGE_SIZE = 1000
#: Longer tokens are refused unread.
MAX_TOKEN_LENGTH = 256


def page_size(requested: int) -> int:
    """``requested`` as a page size: 0 is the default, above the maximum is the maximum; negative is refused."""
    if requested < 0:
        raise ValidationError([f"page_size: {requested} is below the minimum 0"])
    return min(requested or DEFAULT_PAGE_SIZE, MAX_PAGE_SIZE)


def encode(position: int, scope: str) -> str:
    raw = json.dumps({"at": position, "of": _fingerprint(scope)}, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode(token: str, scope: str) -> int:
    """The position a token stands for; ValidationError if it is not one of ours for ``scope``."""
    bad = ValidationError([f"page_token: {token[:40]!r} is not a page token of this list; "
                           "pass the next_page_token of the previous page, or none for the first"])
    if len(token) > MAX_TOKEN_LENGTH:
        raise bad
    try:
        data = json.loads(base64.urlsafe_b64decode(token + "=" * (-len(token) % 4)))
    except (binascii.Error, ValueError, UnicodeDecodeError):
        raise bad from None
    if not isinstance(data, dict) or data.get("of") != _fingerprint(scope) or type(data.get("at")) is not int:
        raise bad
    return data["at"]


def _fingerprint(scope: str) -> str:
    return hashlib.sha256(scope.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class RevisionPage:
    """Which revisions a page of the journal holds: at most ``size`` of them, the newest being ``upto``."""

    size: int
    upto: int
    scope: str

    def token_after(self, oldest: int) -> str:
        """The token of the page after one whose oldest revision is ``oldest``."""
        return encode(oldest - 1, self.scope)


def revision_page(engine, requested_size: int, token: str) -> RevisionPage:  # noqa: ANN001
    """The page of ``engine``'s journal that ``requested_size`` and ``token`` ask for (newest first)."""
    scope = f"revisions:{engine.journal.path}"
    size = page_size(requested_size)
    upto = decode(token, scope) if token else engine.head
    return RevisionPage(size, min(upto, engine.head), scope)
