"""Page tokens: opaque, round-trip, refused when foreign or forged."""

from __future__ import annotations

import pytest

from loom import ValidationError
from loom.services import _pages


def test_a_token_round_trips_within_its_scope():
    assert _pages.decode(_pages.encode(41, "revisions:/a/journal.sqlite3"), "revisions:/a/journal.sqlite3") == 41


@pytest.mark.parametrize("token", [
    _pages.encode(41, "revisions:/b/journal.sqlite3"),  # another journal's
    "not-a-token", "e30", "x" * 300, _pages.encode(41, "x")[:-2],
])
def test_a_foreign_or_forged_token_is_refused_by_name(token: str):
    with pytest.raises(ValidationError) as err:
        _pages.decode(token, "revisions:/a/journal.sqlite3")
    assert err.value.problems == [f"page_token: {token[:40]!r} is not a page token of this list; pass the "
                                  "next_page_token of the previous page, or none for the first"]


def test_page_sizes_default_and_cap():
    assert (_pages.page_size(0), _pages.page_size(7), _pages.page_size(10**6)) == (100, 7, 1000)
    with pytest.raises(ValidationError, match="page_size: -3 is below the minimum 0"):
        _pages.page_size(-3)
