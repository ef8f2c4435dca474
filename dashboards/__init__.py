"""zendyn.dashboards: the Rerun dashboard of a run (the schema graph, level latencies,
per-actor timing, workers, the robot, and Q_D beside Pinocchio), and starting it for a run
(`launch`). It may import the schema, the runtime and the lab and deployment beside it,
never the command line (docs/architecture.md)."""
