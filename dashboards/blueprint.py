"""The dashboard's layout, composed from small functions that each return one part: the
batch's firing timeline and the schema's groups on top, latencies, the robot and the
workers below."""

from __future__ import annotations

import rerun.blueprint as rrb

from .timeline import visual_bounds

__all__ = ["blueprint"]


def timeline_view(workers: int) -> rrb.Container:
    x_range, y_range = visual_bounds(workers)
    return rrb.Vertical(
        rrb.Spatial2DView(
            origin="timeline",
            contents=["$origin/**", "- /timeline/summary"],
            name="Firing timeline of the batch under the cursor (a row per worker)",
            visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range),
        ),
        rrb.TextDocumentView(origin="timeline/summary", name="The batch and its critical path"),
        row_shares=[5, 1],
    )


def schema_view() -> rrb.Container:
    return rrb.Tabs(
        rrb.GraphView(
            origin="schema/groups", name="Object schema: a node per kind and depth (x: depth)"
        ),
        rrb.GraphView(origin="schema/graph", name="Every node (x: emerged level)"),
    )


def series(*views: tuple[str, str]) -> rrb.Container:
    """Time series views (origin, name) stacked."""
    return rrb.Vertical(*(rrb.TimeSeriesView(origin=origin, name=name) for origin, name in views))


def latency_view() -> rrb.Container:
    return series(
        ("latency/level", "Level latency, ms per batch"),
        ("latency/window", "Level latency p50 / p99 over the last 50 batches (fewer at first), ms"),
    )


def tick_view() -> rrb.Container:
    return series(
        ("latency/tick", "Tick latency = queueing in the window + the DAG, ms"),
        ("actors/compute", "Compute per kind, ms per batch"),
    )


def robot_view() -> rrb.Container:
    return rrb.Tabs(
        rrb.Spatial3DView(
            origin="/",
            contents=["+ /robot/**", "+ /frames/**", "+ /tf_static/**"],
            name="Robot (the run's q and A_0k)",
        ),
        rrb.TimeSeriesView(origin="tau", name="Q_D per joint: zendyn and Pinocchio"),
    )


def workers_view() -> rrb.Container:
    return rrb.Vertical(
        rrb.TimeSeriesView(origin="workers", name="Workers: messages/s, alive"),
        rrb.Tabs(
            rrb.TextDocumentView(origin="actors/critical_path", name="Critical path"),
            rrb.TextDocumentView(origin="actors/slowest", name="Slowest actors"),
            rrb.TextDocumentView(origin="hosting", name="Which worker hosts which actors"),
        ),
    )


def blueprint(workers: int = 3) -> rrb.Blueprint:
    """Timeline and schema | latencies, tick latency, robot, workers."""
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(timeline_view(workers), schema_view(), column_shares=[3, 2]),
            rrb.Horizontal(latency_view(), tick_view(), robot_view(), workers_view()),
            row_shares=[3, 2],
        ),
        collapse_panels=True,
    )
