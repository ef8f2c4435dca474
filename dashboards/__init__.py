"""zendyn.dashboards: the Rerun dashboard of a run (the schema graph, level latencies,
per-actor timing, workers, the robot, and Q_D beside Pinocchio)."""
