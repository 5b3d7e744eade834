"""A real, complete TuneResult to build test results on: one lti tune per test process."""

from __future__ import annotations

import copy
import functools


@functools.cache
def _lti_tune() -> dict:
    import anyio

    import urtune
    from urtune.results import slim_result
    from urtune_lti import LtiDriver

    async def go():
        async with LtiDriver() as d:
            return await urtune.tune(d, urtune.TuneSpec())

    return slim_result(anyio.run(go).model_dump(mode="json"), "none")


def lti_result() -> dict:
    """A default lti tune's result JSON (records dropped), a fresh copy for the caller to edit."""
    return copy.deepcopy(_lti_tune())
