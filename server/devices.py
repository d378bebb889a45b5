"""Which devices feed the runtime: the simulated robot or the hardware links.

``start_devices(settings, runtime, stack)`` starts them inside ``stack`` (an
``AsyncExitStack`` owned by the app's lifespan) so they stop in reverse order at shutdown.

* Sim mode (``--sim`` or no device URL): the in-process simulated robot
  (``server.simfeed.InProcessSim``). Its fault hooks are at ``runtime.sim``.
"""

from __future__ import annotations

import contextlib
from typing import Any

from server.runtime import RobotRuntime
from server.settings import Settings


async def start_devices(settings: Settings, runtime: RobotRuntime, stack: contextlib.AsyncExitStack) -> Any:
    """Start the devices for ``settings`` feeding ``runtime``; returns the sim (or None)."""
    from server.simfeed import InProcessSim
    from sim.simulation import SimConfig

    feed = InProcessSim(runtime, SimConfig(seed=settings.sim.seed))
    await feed.start()
    stack.push_async_callback(feed.stop)
    runtime.sim = feed
    return feed
