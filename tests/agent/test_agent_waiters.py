"""Waiters of `propose` with `wait` resolve by (index, term), never by index alone."""

from __future__ import annotations

import asyncio

import pytest

from rafting.waiters import ProposalLost, Waiters


def _run(body):
    return asyncio.run(body())


def test_the_entry_applied_at_the_index_with_the_proposals_term_is_a_success():
    async def body():
        w = Waiters()
        f = w.expect(22, 2)
        w.applied(22, 2)
        return await f
    assert _run(body) == 2


def test_another_terms_entry_at_the_index_means_superseded():
    async def body():
        w = Waiters()
        f = w.expect(22, 2)
        w.applied(21, 2)
        assert not f.done()
        w.applied(22, 3)  # a later leader's no-op replaced the proposal
        with pytest.raises(ProposalLost, match="superseded, retry") as exc:
            await f
        assert (exc.value.outcome, exc.value.index, exc.value.term) == ("superseded", 22, 2)
        assert len(w) == 0
    _run(body)


def test_a_snapshot_that_jumps_past_the_index_leaves_the_outcome_unknown():
    async def body():
        w = Waiters()
        below, at, above = w.expect(5, 1), w.expect(9, 1), w.expect(12, 1)
        w.skipped_through(9, 1)
        with pytest.raises(ProposalLost) as exc:
            await below
        assert exc.value.outcome == "unknown"
        assert await at == 1  # the snapshot's last entry is known by its term
        assert not above.done()
    _run(body)
