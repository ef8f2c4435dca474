"""The Rerun dashboard of a real run, read back with Rerun's own reader."""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from conftest import zendyn_json
from rerun.chunk import RrdReader
from zendyn.schema import build_schema, load_robot


@pytest.fixture(autouse=True)
def _rerun_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keep Rerun's files (and analytics) out of the home folder."""
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))


def read(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> column name -> every value logged (rows of all chunks, in order)."""
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path.startswith("/__"):  # the recording's own properties
            continue
        table = chunk.to_record_batch()
        for field in table.schema:
            if not pa.types.is_timestamp(field.type):  # log_time: not needed, not convertible
                out[chunk.entity_path][field.name] += table.column(field.name).to_pylist()
    return out


def test_recording_of_a_run(tmp_path: Path) -> None:
    rrd, ticks, batch = tmp_path / "run.rrd", 400, 8
    summary = zendyn_json("run", "--robot", "ur5", "--ticks", str(ticks), "--batch", str(batch),
                          "--rerun-save", str(rrd), "--json", "-", "--quiet")  # fmt: skip
    data = read(rrd)
    schema = build_schema(load_robot("ur5"))
    graph = data["/schema/graph"]
    (ids,) = graph["GraphNodes:node_ids"]
    (edges,) = graph["GraphEdges:edges"]
    assert sorted(ids) == sorted(str(n.id) for n in schema.nodes)
    assert len(edges) == sum(len(n.input_ids()) for n in schema.nodes)
    assert {(e["first"], e["second"]) for e in edges} == {
        (str(s), str(n.id)) for n in schema.nodes for s in n.input_ids()
    }
    (positions,) = graph["GraphNodes:positions"]
    depth = {str(n.id): n.depth for n in schema.nodes}
    assert all(x == depth[i] * 200.0 for i, (x, _y) in zip(ids, positions, strict=True))  # by level
    batches = ticks // batch
    for level in summary["levels"]:
        series = data[f"/latency/level/{level['level']}"]
        values = np.concatenate(series["Scalars:scalars"])
        assert len(series["tick"]) == batches == len(values)
        assert np.percentile(values, 50) == pytest.approx(level["p50_ms"], rel=1e-9)
        assert np.percentile(values, 99) == pytest.approx(level["p99_ms"], rel=1e-9)
    assert len(data["/latency/tick"]["tick"]) == batches
    for s in range(1, 7):
        ours = np.concatenate(data[f"/tau/zendyn/{s}"]["Scalars:scalars"])
        theirs = np.concatenate(data[f"/tau/pinocchio/{s}"]["Scalars:scalars"])
        assert len(ours) == len(theirs) == ticks
        assert np.max(np.abs(ours - theirs)) < 1e-9
    assert any(k.startswith("/actors/compute/") for k in data) and "/actors/critical_path" in data
    assert all(f"/frames/link{k}" in data for k in range(1, 7))  # frames from the run's A_0k
    for name in schema.robot.joint_names:  # the URDF's geometry, driven by the run's q
        assert len(data[f"/robot/joints/{name}"]["tick"]) == ticks
    assert "/hosting" in data and os.path.getsize(rrd) > 10_000
