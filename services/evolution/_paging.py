"""Pagination of the List RPCs (AIP-158): page sizes, and opaque page tokens bound to their query.

A page token is the URL-safe base64 (unpadded) of a small JSON object: the
offset of the page's first item and a fingerprint of the query it belongs to
(the RPC and every request field but page_size and page_token).  A token from
another query, or anything that does not decode, is INVALID_ARGUMENT naming it.
Offsets are stable because the lists only grow at their end: sessions oldest
first, generations by number, the log oldest first.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import json
from dataclasses import dataclass

from loom._exceptions import ValidationError

#: How long a token may be before it is refused without decoding it.
MAX_TOKEN_LENGTH = 256


@dataclass(frozen=True)
class PageSize:
    """A List RPC's page sizes: the size page_size 0 means, and the largest a page is."""

    default: int
    maximum: int


SESSIONS = PageSize(default=100, maximum=1000)
GENERATIONS = PageSize(default=20, maximum=100)
OPERATIONS = PageSize(default=100, maximum=1000)


@dataclass(frozen=True)
class Page:
    """The slice a request asks for: ``offset`` and ``size`` items, and the query's fingerprint."""

    offset: int
    size: int
    query: str

    def next_token(self, more: bool) -> str:
        """The next_page_token: empty on the last page (when ``more`` is false)."""
        return encode(self.offset + self.size, self.query) if more else ""


def fingerprint(rpc: str, *fields: object) -> str:
    """A short digest naming a query: the RPC and its request fields other than the page's own."""
    text = json.dumps([rpc, *fields], separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def encode(offset: int, query: str) -> str:
    raw = json.dumps({"o": int(offset), "q": query}, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).rstrip(b"=").decode("ascii")


def _decode(token: str, query: str) -> int | None:
    if len(token) > MAX_TOKEN_LENGTH:
        return None
    try:
        raw = base64.b64decode(token + "=" * (-len(token) % 4), altchars=b"-_", validate=True)
        data = json.loads(raw)
    except (binascii.Error, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(data, dict) or set(data) != {"o", "q"} or data["q"] != query:
        return None
    offset = data["o"]
    if not isinstance(offset, int) or isinstance(offset, bool) or offset < 0:
        return None
    return offset


def page(page_size: int, page_token: str, sizes: PageSize, query: str) -> Page:
    """The page a request's page_size and page_token ask for; ValidationError naming every bad field."""
    problems = []
    if page_size < 0:
        problems.append(f"page_size: {page_size} is negative (0 means the default {sizes.default})")
    offset = 0
    if page_token:
        decoded = _decode(page_token, query)
        if decoded is None:
            shown = page_token if len(page_token) <= 40 else page_token[:37] + "..."
            problems.append(f"page_token: {shown!r} is not a page token of this list (pass the next_page_token of "
                            f"the previous page of the same request, or none for the first page)")
        else:
            offset = decoded
    if problems:
        raise ValidationError(problems)
    size = sizes.default if page_size == 0 else min(page_size, sizes.maximum)
    return Page(offset, size, query)
