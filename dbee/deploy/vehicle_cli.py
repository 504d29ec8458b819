"""Run the simulated vehicle on its own, in real time or time-scaled, for scripts/deploy.py to talk to.

    python -m dbee.deploy.vehicle_cli --connect udpout:127.0.0.1:14550 --backend newton --time-scale 0.1
    python -m dbee.deploy.vehicle_cli --connect udpout:127.0.0.1:14550 --backend static --duration 30

``newton``: the physics on the terrain map (on a shared CPU about 0.15-0.3 of real time at 1 ms steps:
run it, and deploy.py, with the same --time-scale). ``static``: the robot on a test stand, cheap enough
for real time; what the runtime's loop-timing measurement uses. ``--stream-rate`` sets every telemetry
stream before the runtime asks (a --dry-run runtime asks nothing).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from dbee.deploy.link import MonotonicClock, sigterm_as_interrupt
from dbee.deploy.sim_vehicle import STREAMS, SimVehicle, VehicleConfig
from dbee.deploy.terrain_map import TERRAIN_NAMES, TerrainSpec


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default="udpout:127.0.0.1:14550", help="where the runtime listens")
    p.add_argument("--backend", choices=["newton", "static"], default="newton")
    p.add_argument("--terrain", choices=TERRAIN_NAMES, default="gap8")
    p.add_argument("--stair-distance", type=float, default=1.0, help="[m] spawn to the step edge")
    p.add_argument("--physics-dt", type=float, default=1.0e-3, help="[s] Newton physics step")
    p.add_argument("--time-scale", type=float, default=1.0, help="1 = real time")
    p.add_argument("--duration", type=float, default=math.inf, help="[s] of vehicle time")
    p.add_argument("--stream-rate", type=float, default=None, help="[Hz] initial rate of every stream")
    p.add_argument("--tlog", type=Path, default=None, help="the vehicle's own .tlog")
    a = p.parse_args(argv)
    clock = MonotonicClock(a.time_scale)
    if a.backend == "static":
        from dbee.deploy.vehicle_backend import StaticBackend

        backend = StaticBackend()
    else:
        from dbee.deploy.vehicle_backend import NewtonBackend

        backend = NewtonBackend(TerrainSpec(a.terrain, a.stair_distance).build(), physics_dt=a.physics_dt)
    cfg = VehicleConfig(connect=a.connect, tlog=a.tlog)
    if a.stream_rate is not None:
        cfg.rates_hz.update({name: a.stream_rate for name in STREAMS})
    vehicle = SimVehicle(cfg, backend, clock)
    print(f"simulated vehicle ({a.backend}) -> {a.connect}, time scale {a.time_scale}", flush=True)
    with sigterm_as_interrupt() as stop:  # a stop by SIGTERM closes the .tlog like Ctrl-C does
        try:
            vehicle.serve(a.duration, stop=stop)
        except KeyboardInterrupt:
            pass
        finally:
            vehicle.close()
    received = {k[3:]: v for k, v in sorted(vehicle.counts.items()) if k.startswith("rx_")}
    tlog = f", {vehicle.tlog.count} packets in {vehicle.tlog.path}" if vehicle.tlog is not None else ""
    print(f"vehicle stopped at {vehicle.boot_ms() * 1e-3:.1f} s{tlog}; received {received}", flush=True)
    return 0


if __name__ == "__main__":
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    sys.exit(main())
