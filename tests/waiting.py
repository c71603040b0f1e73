"""Waiting in tests for something real processes and sockets do: poll a predicate until it holds."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def wait_until(predicate: Callable[[], T], timeout: float, step: float = 0.05) -> T:
    """Call ``predicate`` every ``step`` s until it returns something true or ``timeout`` s pass;
    its last value (so that ``assert wait_until(...)`` shows what it saw)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(step)
    return predicate()
