"""Waiting with a timeout without losing a cancellation.

On Python 3.11 `asyncio.wait_for` returns the awaited result when the task
that waits is cancelled in the same turn as that result arrives (CPython
gh-86296, fixed in 3.12 by rebuilding wait_for on `asyncio.timeout`).  A loop
around such a wait then never ends: a node asked to stop cancels its tasks,
one of them carries on, and the process hangs until it is SIGKILLed.
`asyncio.timeout` has no such race, so every timed wait in rafting goes
through it."""

from __future__ import annotations

import asyncio


async def wait_set(event: asyncio.Event, timeout: float) -> bool:
    """Wait up to `timeout` s for `event`; True if it is set."""
    try:
        async with asyncio.timeout(timeout):
            await event.wait()
    except TimeoutError:
        return event.is_set()
    return True
