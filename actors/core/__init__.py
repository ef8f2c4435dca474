"""The runtime's decisions (layer 1): `DriverCore` and `WorkerCore` with their typed events
and instructions, placement, a worker's hosting and batches, recovery, the cost model, and
`LocalRun`, the whole runtime in one process. No Zenoh: imports the schema and `data`."""
