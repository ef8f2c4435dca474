"""The dashboard's layout, composed from small functions that each return one part."""

from __future__ import annotations

import rerun.blueprint as rrb

__all__ = ["blueprint"]


def schema_view() -> rrb.View:
    return rrb.GraphView(origin="schema/graph", name="Object schema (x: emerged level)")


def latency_view() -> rrb.Container:
    return rrb.Vertical(
        rrb.TimeSeriesView(origin="latency/level", name="Level latency, ms per batch"),
        rrb.TimeSeriesView(origin="latency/window", name="Level latency p50 / p99, ms"),
        rrb.TimeSeriesView(origin="latency/tick", name="Tick latency, ms"),
    )


def actors_view() -> rrb.Container:
    return rrb.Vertical(
        rrb.TimeSeriesView(origin="actors/compute", name="Compute per kind, ms per batch"),
        rrb.Horizontal(
            rrb.TextDocumentView(origin="actors/slowest", name="Slowest actors"),
            rrb.TextDocumentView(origin="actors/critical_path", name="Critical path"),
        ),
    )


def workers_view() -> rrb.Container:
    return rrb.Vertical(
        rrb.TimeSeriesView(origin="workers", name="Workers: messages/s, alive"),
        rrb.TextDocumentView(origin="hosting", name="Which worker hosts which actors"),
    )


def robot_view() -> rrb.Container:
    return rrb.Vertical(
        rrb.Spatial3DView(
            origin="/",
            contents=["+ /robot/**", "+ /frames/**", "+ /tf_static/**"],
            name="Robot (the run's q and A_0k)",
        ),
        rrb.TimeSeriesView(origin="tau", name="Q_D per joint: zendyn and Pinocchio"),
    )


def blueprint() -> rrb.Blueprint:
    """Schema and latencies | robot and Q_D | actors and workers."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(schema_view(), latency_view()),
            robot_view(),
            rrb.Vertical(actors_view(), workers_view()),
        ),
        collapse_panels=True,
    )
