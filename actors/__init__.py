"""zendyn.actors: the runtime. Its core (layer 1: the driver's and workers' decisions in
`driver_core` and `worker_core`, their events, placements, keys, the wire format, the data
bus over Zenoh or memory, the in-memory runner `local`, the cost model) imports only the
schema; its Zenoh shells (layer 2: `run`, `driver`, `worker` and what they use, and the
measurements over them: `report`, `analyze`, `bench`, `calibrate`, `peers`) import the
core too; `cli`, the command line, is the top layer (docs/architecture.md)."""
