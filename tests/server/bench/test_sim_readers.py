"""``server/bench/sim_readers.py``: the real drivers read an EmbeddedSim and drive it."""

from __future__ import annotations

from server.bench.sim_readers import read
from sim.embedded import EmbeddedSim


async def test_the_drivers_receive_scans_and_the_robot_moves() -> None:
    async with EmbeddedSim() as sim:
        start = sim.true_pose()
        scans = await read(sim.laser_url, sim.compass_url, sim.plc_url, 1.0)
        moved = sim.true_pose()
    assert scans >= 3  # MD at 10 Hz for about 1.5 s, after the drivers connect
    assert abs(moved.x_m - start.x_m) + abs(moved.y_m - start.y_m) > 0.01  # set_tracks reached the sim
