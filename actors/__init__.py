"""zendyn.actors: the runtime, a package per layer (docs/architecture.md).

- `core` (layer 1): the driver's and workers' decisions (`DriverCore`, `WorkerCore`), their
  events, placements, batches, the cost model and `LocalRun`, the whole runtime in memory;
- `data` (layer 1): the wire format, the key space, the bus over Zenoh or memory, the
  Zenoh configurations, trajectories;
- `ros2` (layer 1): ROS 2 formats without a ROS install (bags, CDR, rmw_zenoh's keys);
- `shells` (layer 2): `Run` with its `Driver`, and `Worker`, over Zenoh, and what they use;
- `measure` (layer 2): the run's report, analysis, benchmark and calibration; `peers`
  (layer 2) the Dask, Ray and dora-rs side of the benchmark;
- `cli` (layer 4): the command line.

The names below load on first use (PEP 562): importing a core module imports no shell.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from zendyn.schema.lazy import first_use

if TYPE_CHECKING:
    from .core.local import Faults, LocalRun
    from .core.options import RunOptions
    from .data.trajectory import Trajectory, load_trajectory, make_trajectory
    from .shells.run import Run
    from .shells.worker import Worker

_WHERE = {
    "core.local": ("Faults", "LocalRun"),
    "core.options": ("RunOptions",),
    "data.trajectory": ("Trajectory", "load_trajectory", "make_trajectory"),
    "shells.run": ("Run",),
    "shells.worker": ("Worker",),
}
__getattr__ = first_use(__name__, _WHERE)


__all__ = [
    "Faults", "LocalRun", "Run", "RunOptions", "Trajectory", "Worker", "load_trajectory",
    "make_trajectory",
]  # fmt: skip
