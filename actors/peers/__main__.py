"""The peer side of `zendyn bench --peers`, run inside the loopback-only namespace.

Reads the run description from `--folder`, measures each engine at each batch size and
writes the results to `<folder>/peers.json`. Not meant to be started by hand.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..data.description import schema_from_description
from . import DISTRIBUTIONS, installed
from .measure import measure
from .tasks import NodeTasks


@contextmanager
def _ray(args: argparse.Namespace) -> Iterator[None]:
    """A Ray instance of this process only, its files in the benchmark's folder."""
    import ray

    ray.init(
        num_cpus=max(args.workers, os.cpu_count() or 1), include_dashboard=False,
        _temp_dir=str(args.folder), object_store_memory=512 * 2**20, log_to_driver=False,
    )  # fmt: skip
    try:
        yield
    finally:
        ray.shutdown()


def _measure(
    name: str, start: Callable[[], Any], args: argparse.Namespace, schema: Any
) -> Iterator[dict[str, Any]]:
    """Start one engine, measure it at every batch size, close it."""
    t0 = time.perf_counter()
    engine = start()
    startup = time.perf_counter() - t0
    try:
        for batch in (int(b) for b in args.batches.split(",")):
            row = measure(engine, schema, batch, args.window, args.seconds)
            yield {"engine": name, "mode": engine.mode, **row, "startup_s": startup}
    finally:
        engine.close()


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m zendyn.actors.peers")
    p.add_argument("--folder", type=Path, required=True)
    p.add_argument("--engines", required=True)
    p.add_argument("--workers", type=int, default=3)
    p.add_argument("--batches", default="1")
    p.add_argument("--window", type=int, default=8)
    p.add_argument("--seconds", type=float, default=2.0)
    args = p.parse_args()
    description = json.loads((args.folder / "description.json").read_text())
    schema = schema_from_description(description)
    tasks = NodeTasks(schema)
    results: list[dict[str, Any]] = []

    def record(rows: Iterator[dict[str, Any]]) -> None:
        for row in rows:
            results.append(row)
            print(json.dumps(row), flush=True)

    engines = args.engines.split(",")
    if "dask" in engines:
        from .dask_engine import DaskEngine

        record(_measure("dask", lambda: DaskEngine(tasks, description, args.workers), args, schema))
    if "ray" in engines:
        from .ray_engine import RAY_MODES, RayEngine

        with _ray(args):
            for mode in RAY_MODES:
                start = lambda m=mode: RayEngine(tasks, description, args.workers, m, args.window)  # noqa: E731
                record(_measure("ray", start, args, schema))
    if "dora" in engines:
        from .dora_engine import run_dora

        record(run_dora(schema, args.folder, args.workers, args.batches, args.window, args.seconds))
    interfaces = sorted(name for _, name in socket.if_nameindex())
    versions = {m: v for m in DISTRIBUTIONS.values() if (v := installed(m)) is not None}
    out = {"interfaces": interfaces, "versions": versions, "rows": results}
    (args.folder / "peers.json").write_text(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
