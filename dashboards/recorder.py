"""Turn a run's telemetry and values into Rerun data. No Zenoh here: the dashboard process
feeds it, and tests can feed it directly.

Level latency of a batch at emerged depth d: from the moment every input of the actors at
depth d was available to the moment the last of them finished, merged over workers by
maximum; the same definition as the run's `--json` summary, from the same spans. Series
are buffered and sent with `send_columns` (one call per series per flush), never point by
point; each batch's firing timeline is logged at its first tick. Timeline `tick`: a
batch's first tick.
"""

from __future__ import annotations

import bisect
import os
from collections import defaultdict, deque
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.urdf
from zendyn.actors.core.levels import widen
from zendyn.schema import MalformedPayloadError, NodeId, Schema, pinocchio_tau

from .graph import group_graph, group_id, groups, schema_graph
from .timeline import Firing, critical_path, timeline_entities

__all__ = ["RecentLatencies", "Recorder"]


def _urdf_tree(path: Path | None) -> rr.urdf.UrdfTree | None:
    """The URDF's geometry, where the file (and its meshes) is on this host."""
    if path is None or not path.is_file():
        return None
    share = next(
        (p for p in path.parents if p.name == "share" and (p / "example-robot-data").is_dir()), None
    )
    if (
        share is not None and "ROS_PACKAGE_PATH" not in os.environ
    ):  # package://example-robot-data/...
        os.environ["ROS_PACKAGE_PATH"] = str(share)
    try:
        return rr.urdf.UrdfTree.from_file_path(path, entity_path_prefix="robot")
    except Exception:
        return None


TIMELINE = "tick"
# the newest batches' timelines logged per flush (4 a second): 200 batches a second at most
# (one costs the dashboard about 3 ms; 200 a flush made it fall behind a run of 550 a second)
TIMELINES_PER_FLUSH = 50
UNMATCHED = 4096  # batches kept waiting for their other half (spans or values), at most


class RecentLatencies:
    """The latest `size` latencies of one level, kept sorted: their p50 and p99 per batch
    in a bisect or two (numpy's percentile of the window cost a fifth of the dashboard's
    time; the same linear interpolation between the closest ranks)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.order: deque[float] = deque()  # as they came
        self.sorted: list[float] = []

    def add(self, ms: float) -> None:
        self.order.append(ms)
        bisect.insort(self.sorted, ms)
        if len(self.order) > self.size:
            del self.sorted[bisect.bisect_left(self.sorted, self.order.popleft())]

    def percentile(self, p: float) -> float:
        rank = (len(self.sorted) - 1) * p / 100
        lo = int(rank)
        hi = min(lo + 1, len(self.sorted) - 1)
        low, high = self.sorted[lo], self.sorted[hi]
        return low + (high - low) * (rank - lo)


def _bounded(pending: dict[int, Any]) -> None:
    """Forget the oldest batches of a dict that waits for something that may never come (a
    span message is dropped under congestion)."""
    while len(pending) > UNMATCHED:
        del pending[min(pending)]


class Recorder:
    """Buffers a run's data and writes it to a Rerun recording on `flush()`."""

    def __init__(
        self,
        schema: Schema,
        rec: rr.RecordingStream,
        window: int = 50,
        urdf: Path | None = None,
        run: str = "run",
        lanes: Sequence[Sequence[str]] = (),
    ) -> None:
        self.schema, self.rec, self.window, self.run = schema, rec, window, run
        self.urdf = _urdf_tree(urdf)
        self.lanes = [list(lane) for lane in lanes]  # with lanes, a batch is one lane's
        self.workers: list[str] = sorted({w for lane in self.lanes for w in lane})
        self.paper_level = {name: kind.paper_level for name, kind in schema.kinds().items()}
        self.group_ids = [group_id(*g) for g in groups(schema)]
        self.group_ms: dict[str, float] = {}  # group id -> compute ms in its latest batch
        self.feeds: dict[tuple[str, int], set[tuple[str, int]]] = {}
        self.timelines: list[tuple[int, int, list[Firing]]] = []  # first, ticks, firings
        self.tick_seen: dict[int, tuple[float, float]] = {}  # first -> inputs seen, Q_D seen
        self.dag: dict[int, float] = {}  # first -> the batch's first firing's start
        self.joint_values: list[tuple[int, np.ndarray]] = []  # (first tick, q (ticks, n))
        self.layouts: dict[str, dict[str, Any]] = {}
        self.pending: dict[int, dict[str, list[list[float]]]] = defaultdict(
            lambda: defaultdict(list)
        )
        self.series: dict[str, list[tuple[int, float]]] = defaultdict(list)
        self.levels: dict[int, RecentLatencies] = {}  # depth -> its latest `window` ms
        self.group_time: dict[tuple[str, int], list[float]] = defaultdict(lambda: [0.0, 0.0])
        self.inputs: dict[int, dict[str, np.ndarray]] = defaultdict(dict)
        self.seen_inputs: dict[int, float] = {}
        self.tau: dict[int, dict[int, np.ndarray]] = defaultdict(dict)
        self.tau_times: dict[int, float] = {}
        self.frames: dict[int, dict[int, np.ndarray]] = defaultdict(dict)
        self.counters: dict[str, dict[str, float]] = {}
        self.latest_tick = 0
        self.critical: tuple[int, list[Firing]] | None = None  # the latest batch's firings
        self.completed_batches = 0

    # --- static ---------------------------------------------------------------------------
    def log_schema(self, hosting: Mapping[str, Sequence[str]]) -> None:
        """The graphs (groups, and every node), and which worker hosts which actors (static)."""
        nodes, edges = schema_graph(self.schema)
        self.rec.log("schema/graph", nodes, edges, static=True)
        self.rec.log("schema/groups", *group_graph(self.schema, self.run), static=True)
        self.workers = sorted(set(self.workers) | set(hosting))
        if self.urdf is not None:
            self.urdf.log_urdf_to_recording(self.rec)
        lines = ["| worker | actors | kinds |", "|---|---|---|"]
        for worker, ids in sorted(hosting.items()):
            kinds = sorted({NodeId.parse(i).kind for i in ids})
            lines.append(f"| {worker} | {len(ids)} | {', '.join(kinds)} |")
        self.rec.log(
            "hosting", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True
        )

    def layout(self, layout: dict[str, Any]) -> None:
        """A worker's groups (their nodes, kinds and depths); links are derived from them. A
        MalformedPayloadError, and nothing kept, if it names nodes or kinds not in the schema."""
        try:
            nodes = [self.schema.node(NodeId.parse(i)) for ids in layout["groups"] for i in ids]
        except (KeyError, ValueError):
            nodes = []
        if not nodes or not set(layout["kinds"]) <= set(self.paper_level):
            msg = f"layout of {layout['worker']}: nodes or kinds not in the run's schema"
            raise MalformedPayloadError(msg)
        self.layouts[layout["worker"]] = layout
        if layout["worker"] not in self.workers:
            self.workers = sorted([*self.workers, layout["worker"]])
        self._derive_feeds()

    def _lane(self, worker: str) -> list[str]:
        """The workers that compute a batch with `worker` (all of them without lanes)."""
        return next((lane for lane in self.lanes if worker in lane), sorted(self.layouts))

    def _derive_feeds(self) -> None:
        """For each worker's group, the groups on other workers of its lane that feed it."""
        self.feeds = {}
        for worker, lay in self.layouts.items():
            lane = set(self._lane(worker))
            made = {
                node: (w, g)
                for w, other in self.layouts.items()
                if w in lane
                for g, ids in enumerate(other["groups"])
                for node in ids
            }
            for g, ids in enumerate(lay["groups"]):
                sources = {
                    made[str(i)]
                    for node in ids
                    for i in self.schema.node(NodeId.parse(node)).input_ids()
                    if str(i) in made
                }
                self.feeds[(worker, g)] = {s for s in sources if s[0] != worker}

    # --- telemetry --------------------------------------------------------------------------
    def spans(self, worker: str, rows: np.ndarray) -> None:
        """Rows (first tick, ticks, group, inputs available, start, end, published) from one
        worker, on the driver's clock; a MalformedPayloadError, and nothing kept, unless
        they are that, of a worker whose layout is known, naming its groups."""
        lay = self.layouts.get(worker)
        groups = -1 if lay is None else len(lay["groups"])
        if rows.ndim != 2 or rows.shape[1] != 7 or not len(rows):
            msg = f"spans of {worker}: {rows.shape} values, not rows of 7"
            raise MalformedPayloadError(msg)
        if not (rows[:, 2] >= 0).all() or not (rows[:, 2] < groups).all() or (rows[:, 1] < 1).any():
            msg = f"spans of {worker}: groups or tick counts that its layout does not have"
            raise MalformedPayloadError(msg)
        for row in rows.tolist():  # floats: a numpy row's items cost a call each
            first = int(row[0])
            self.pending[first][worker].append(row)
            self.latest_tick = max(self.latest_tick, first)
        for first in sorted(self.pending):
            if self._complete(first):
                self._batch_done(first, self.pending.pop(first))
        _bounded(self.pending)

    def _complete(self, first: int) -> bool:
        """Every worker of the lane that computed the batch has sent a span per group."""
        got = self.pending[first]
        if not got or not self.layouts:
            return False
        lane = self._lane(next(iter(got)))
        return all(
            w in self.layouts and len(got.get(w, ())) >= len(self.layouts[w]["groups"])
            for w in lane
        )

    def _batch_done(self, first: int, rows: dict[str, list[list[float]]]) -> None:
        firings = [
            self._firing(worker, row) for worker, worker_rows in rows.items() for row in worker_rows
        ]
        depths: dict[int, list[float]] = {}
        compute: dict[str, float] = defaultdict(float)
        for f in firings:
            ms = (f.end - f.start) * 1e3
            compute[f.kind] += ms
            total = self.group_time[(f.worker, f.group)]  # seconds, firings
            total[0] += f.end - f.start
            total[1] += 1
            for d in f.depths:
                widen(depths, d, f.available, f.published)
                self.group_ms[group_id(f.kind, d)] = ms
        for d, (avail, end) in depths.items():
            ms = (end - avail) * 1e3
            recent = self.levels.setdefault(d, RecentLatencies(self.window))
            recent.add(ms)  # fewer in the first window
            self.series[f"latency/level/{d}"].append((first, ms))
            self.series[f"latency/window/p50/{d}"].append((first, recent.percentile(50)))
            self.series[f"latency/window/p99/{d}"].append((first, recent.percentile(99)))
        for kind, ms in compute.items():
            self.series[f"actors/compute/{kind}"].append((first, ms))
        self.completed_batches += 1
        self.critical = (first, firings)
        self.timelines.append((first, int(rows[next(iter(rows))][0][1]), firings))
        del self.timelines[:-TIMELINES_PER_FLUSH]  # drawn at the flush, the newest only
        self.dag[first] = min(f.start for f in firings)
        _bounded(self.dag)
        self._split(first)

    def _firing(self, worker: str, row: list[float]) -> Firing:
        """A span row (first tick, ticks, group, available, start, end, published) of a
        worker's, with what its layout says of the group."""
        lay, g = self.layouts[worker], int(row[2])
        kind = lay["kinds"][g]
        return Firing(
            worker, g, kind, tuple(lay["depths"][g]), len(lay["groups"][g]),
            self.paper_level.get(kind, "0"), row[3], row[4], row[5], row[6],
        )  # fmt: skip

    def _critical_table(self, first: int, chain: list[Firing]) -> str:
        """The critical path as markdown, last step first."""
        lines = [
            f"Batch at tick {first}, last step first:",
            "",
            "| worker | actors | ms |",
            "|---|---|---|",
        ]
        lines += [f"| {f.worker} | {f.label} | {(f.end - f.start) * 1e3:.3f} |" for f in chain]
        return "\n".join(lines)

    def _split(self, first: int) -> None:
        """Once both halves of a batch are in (values seen by the dashboard, spans), split its
        tick latency: queueing (from its inputs to its first firing: waiting behind the
        batches ahead of it in the window) and the DAG (from there to its last Q_D)."""
        if first not in self.tick_seen or first not in self.dag:
            return
        seen, done = self.tick_seen.pop(first)
        queueing = min(max(0.0, self.dag.pop(first) - seen), done - seen)
        self.series["latency/tick/queueing"].append((first, queueing * 1e3))
        self.series["latency/tick/dag"].append((first, (done - seen - queueing) * 1e3))

    def counters_of(self, worker: str, counters: dict[str, float]) -> None:
        """A worker's counters: message rate since its previous counters."""
        before = self.counters.get(worker)
        self.counters[worker] = counters
        if before is not None and counters["time"] > before["time"]:
            sent = counters["sent"] + counters["published"] - before["sent"] - before["published"]
            rate = sent / (counters["time"] - before["time"])
            self.series[f"workers/{worker}/messages_per_s"].append((self.latest_tick, rate))

    def alive(self, worker: str, up: bool) -> None:
        self.series[f"workers/{worker}/alive"].append((self.latest_tick, 1.0 if up else 0.0))

    # --- values -----------------------------------------------------------------------------
    def input_values(self, kind: str, first: int, values: np.ndarray, now: float) -> None:
        self.inputs[first][kind] = values
        self.seen_inputs.setdefault(first, now)
        self._match(first)

    def result(self, s: int, first: int, values: np.ndarray, now: float) -> None:
        """Q_D of joint s for a batch."""
        self.tau[first][s] = values
        self.tau_times[first] = now
        self._match(first)

    def _match(self, first: int) -> None:
        """Once a batch's Q_D (all joints) and inputs are both in, whichever came last:
        log Q_D beside Pinocchio's rnea for the same inputs, and the tick latency."""
        got = self.inputs.get(first, {})
        have_tau = len(self.tau.get(first, ())) == self.schema.n
        if not have_tau or not {"q", "dq", "ddq", "fext"} <= set(got):
            return
        counts = {len(v) for v in got.values()} | {len(v) for v in self.tau[first].values()}
        if len(counts) > 1:
            del self.tau[first], self.inputs[first]
            msg = f"batch {first}: inputs and Q_D of different tick counts {sorted(counts)}"
            raise MalformedPayloadError(msg)
        tau = np.stack([self.tau[first][j] for j in range(1, self.schema.n + 1)], axis=1)
        del self.tau[first], self.inputs[first]
        seen, done = self.seen_inputs.pop(first), self.tau_times.pop(first)
        self.series["latency/tick"].append((first, max(0.0, done - seen) * 1e3))
        self.tick_seen[first] = (seen, max(seen, done))
        _bounded(self.tick_seen)
        self._split(first)
        ref = pinocchio_tau(self.schema, got["q"], got["dq"], got["ddq"], got["fext"])
        ticks = (first + np.arange(len(tau))).tolist()
        self.joint_values.append((first, got["q"]))
        for j in range(self.schema.n):
            self.series[f"tau/pinocchio/{j + 1}"] += list(
                zip(ticks, ref[:, j].tolist(), strict=True)
            )
            self.series[f"tau/zendyn/{j + 1}"] += list(zip(ticks, tau[:, j].tolist(), strict=True))

    def frame(self, k: int, first: int, values: np.ndarray) -> None:
        """A_0k for a batch (ticks, 4, 4)."""
        self.frames[first][k] = values[-1]

    # --- output -------------------------------------------------------------------------------
    def _log_robot(self) -> None:
        complete = [f for f, links in self.frames.items() if len(links) == self.schema.robot.links]
        for first in sorted(complete)[-10:]:
            links = self.frames[first]
            self.rec.set_time(TIMELINE, sequence=first)
            origins = {0: np.zeros(3)} | {k: links[k][:3, 3] for k in links}
            strips = [
                [origins[p], origins[k]] for k, p in enumerate(self.schema.robot.parents, start=1)
            ]
            self.rec.log("frames/skeleton", rr.LineStrips3D(strips, radii=0.01))
            for k, A in links.items():
                self.rec.log(
                    f"frames/link{k}", rr.Transform3D(translation=A[:3, 3], mat3x3=A[:3, :3])
                )
                self.rec.log(
                    f"frames/link{k}/axes",
                    rr.Arrows3D(
                        vectors=np.eye(3) * 0.08, colors=[[255, 0, 0], [0, 255, 0], [0, 0, 255]]
                    ),
                )
        for first in complete:
            del self.frames[first]

    def flush(self) -> None:
        """Send every buffered series with one `send_columns` call each."""
        for path, points in self.series.items():
            if points:
                ticks, values = zip(*points, strict=True)
                self.rec.send_columns(
                    path,
                    indexes=[rr.TimeColumn(TIMELINE, sequence=np.asarray(ticks, dtype=np.int64))],
                    columns=rr.Scalars.columns(scalars=np.asarray(values, dtype=float)),
                )
                points.clear()
        for first, count, firings in self.timelines:
            self.rec.set_time(TIMELINE, sequence=first)
            entities = timeline_entities(first, count, firings, self.workers, self.feeds)
            for path, parts in entities.items():
                self.rec.log(path, *parts)
        self.timelines.clear()
        if self.group_ms:
            self.rec.set_time(TIMELINE, sequence=self.latest_tick)
            latest = [self.group_ms.get(g, float("nan")) for g in self.group_ids]
            self.rec.log("schema/groups", rr.AnyValues(latest_compute_ms=latest))
        self._log_robot()
        self._log_joints()
        if self.critical is not None:
            self.rec.set_time(TIMELINE, sequence=self.latest_tick)
            table = self._critical_table(self.critical[0], critical_path(self.critical[1]))
            self.rec.log("actors/critical_path", rr.TextDocument(table, media_type="text/markdown"))
            self.rec.log(
                "actors/slowest", rr.TextDocument(self._slowest(), media_type="text/markdown")
            )
            self.critical = None

    def _log_joints(self) -> None:
        """Drive the URDF's geometry with the run's q: one transform column per joint."""
        if self.urdf is None or not self.joint_values:
            self.joint_values.clear()
            return
        ticks = np.concatenate([first + np.arange(len(q)) for first, q in self.joint_values])
        robot = self.schema.robot
        q = robot.joint_values(np.concatenate([q for _, q in self.joint_values]))  # mimics too
        self.joint_values.clear()
        for at, name in enumerate(robot.joint_names):
            joint = self.urdf.get_joint_by_name(name)
            if joint is not None:
                self.rec.send_columns(
                    f"robot/joints/{name}",
                    indexes=[rr.TimeColumn(TIMELINE, sequence=ticks)],
                    columns=joint.compute_transform_columns(q[:, at].tolist()),
                )

    def _slowest(self) -> str:
        lines = ["| worker | actors | mean ms per firing |", "|---|---|---|"]
        means = sorted(
            ((t / n * 1e3, w, g) for (w, g), (t, n) in self.group_time.items()), reverse=True
        )
        for ms, worker, g in means[:10]:
            lay = self.layouts[worker]
            lines.append(f"| {worker} | {lay['kinds'][g]} x{len(lay['groups'][g])} | {ms:.3f} |")
        return "\n".join(lines)
