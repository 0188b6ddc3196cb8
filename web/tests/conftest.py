"""Fixtures of the browser tests; the harness itself is harness.py."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Playwright, sync_playwright


@pytest.fixture(scope="session")
def pw() -> Iterator[Playwright]:
    """One playwright driver for the run; each test starts its own browsers from it."""
    with sync_playwright() as p:
        yield p
