"""Upload + read-back time of 100, 500 and 2000 mission items at 0 %, 10 % and 30 % packet loss.

The vehicle is MAVSDK's MissionRawServer (a fresh one per run) behind the loopback LossyLink proxy,
which drops `loss` of the packets in each direction and duplicates and reorders loss/5 each more.
Run: .venv/bin/python bench/upload.py   (needs the mavsdk test dependency; a few minutes)
"""

from __future__ import annotations

import argparse
import math
import time

from headland.mission.items import Command, Frame, MissionItem
from headland.mission.mavlink.client import MissionClient
from headland.mission.mavlink.link import VehicleLink
from headland.mission.mavlink.testing.lossy_link import LOOPBACK, LossyLink
from headland.mission.mavlink.testing.sim_vehicle import MavsdkVehicle


def rows_mission(n: int) -> list[MissionItem]:
    """Home, then waypoints along 50-point rows with the sprayer switched at each row end."""
    items = [MissionItem(Command.NAV_WAYPOINT, Frame.GLOBAL, lat=45.07, lon=7.61)]
    for i in range(1, n):
        row, along = divmod(i, 50)
        if along == 0:
            items.append(
                MissionItem(Command.DO_SET_SERVO, params=(9.0, 1100.0 + 800.0 * (row % 2), 0.0, 0.0))
            )
        else:
            lat, lon = 45.07 + along * 3.3e-6, 7.61 + row * 2.7e-5
            items.append(
                MissionItem(Command.NAV_WAYPOINT, params=(0.0, 0.0, 0.0, math.nan), lat=lat, lon=lon)
            )
    return items


def run_one(n: int, loss: float, seed: int) -> tuple[bool, float, int, str]:
    with MavsdkVehicle() as vehicle:
        proxy = LossyLink(
            vehicle.port, drop=loss, duplicate=loss / 5, reorder=loss / 5, seed=seed, max_seconds=300
        )
        with proxy, VehicleLink(f"udpout:{LOOPBACK}:{proxy.client_port}") as link:
            link.wait_heartbeat(10.0)  # not timed: MAVSDK beats once a second
            start = time.monotonic()
            result = MissionClient(link).upload_verified(rows_mission(n))
            return result.ok, time.monotonic() - start, result.retransmissions, result.message


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--items", type=int, nargs="+", default=[100, 500, 2000])
    parser.add_argument("--loss", type=float, nargs="+", default=[0.0, 0.1, 0.3])
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    print(f"{'items':>6} {'loss':>5} {'upload+verify s':>16} {'retransmissions':>16}  result")
    for n in args.items:
        for loss in args.loss:
            ok, seconds, resent, message = run_one(n, loss, args.seed)
            print(f"{n:>6} {loss:>5.0%} {seconds:>16.2f} {resent:>16}  {'ok' if ok else message}", flush=True)


if __name__ == "__main__":
    main()
