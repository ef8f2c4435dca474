"""The runtime over Zenoh (layer 2): `Run` with its `Driver`, `Worker`, and what they use
(fetching and serving a run's constants, credentials, access control, local processes,
CPU accounting, the live ROS 2 bridge). It imports the schema and the layer-1 packages."""
