"""rafting.aio: a timed wait that a cancellation always ends (the stop of a
node depends on it; see the module's docstring for the 3.11 race)."""

from __future__ import annotations

import asyncio

import pytest

from rafting.aio import wait_set


async def _loop_until_cancelled(event: asyncio.Event, turns: list[int]) -> None:
    while True:  # the shape of every waiting loop in the agent and transport
        await wait_set(event, 10.0)
        event.clear()
        turns.append(1)


def test_a_cancel_in_the_same_turn_as_the_event_ends_the_loop():
    async def main() -> None:
        event, turns = asyncio.Event(), []
        task = asyncio.create_task(_loop_until_cancelled(event, turns))
        await asyncio.sleep(0)  # the task now waits on the event
        event.set()
        task.cancel()  # same turn: the result and the cancellation race
        with pytest.raises(asyncio.CancelledError):
            await asyncio.wait_for(task, 2.0)
        assert task.cancelled()

    asyncio.run(main())


def test_it_answers_whether_the_event_was_set():
    async def main() -> tuple[bool, bool]:
        event = asyncio.Event()
        missed = await wait_set(event, 0.01)
        asyncio.get_running_loop().call_later(0.01, event.set)
        return missed, await wait_set(event, 2.0)

    assert asyncio.run(main()) == (False, True)
