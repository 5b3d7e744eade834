"""Test doubles of a real robot: an lti plant that says it is real hardware (by its class, or
only once connected, as a robot behind a bridge), counting the commands that would move it."""

import io

from urtune import DriverInfo
from urtune.app.context import CommandContext
from urtune_lti import LtiDriver

MOVED: list[int] = []


class RealLti(LtiDriver):
    """An lti plant that says it is real hardware (class attribute)."""

    real_robot = True

    async def write(self, command):
        MOVED.append(self.k)
        await super().write(command)


class BridgedLti(RealLti):
    """Only the connection tells: the DriverInfo carries the real_robot capability."""

    real_robot = None

    async def connect(self):
        await super().connect()
        i = self._info
        self._info = DriverInfo(i.name, i.joint_names, i.period, i.limits, (*i.capabilities, "real_robot"), i.model, i.extra)
        self.real_robot = True


def ctx_for(cls, **kw):
    ctx = CommandContext(driver_name="lti", command="tune", stdin=io.StringIO(""), stderr=io.StringIO(),
                         stdout=io.StringIO(), **kw)
    ctx.driver_class = lambda: cls  # type: ignore[method-assign]
    return ctx
