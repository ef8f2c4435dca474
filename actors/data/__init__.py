"""What the runtime's messages are and where they go (layer 1): the wire format, the run's
key space, the data bus over Zenoh or memory, Zenoh's configurations, trajectories, the
run's description. It imports the schema and `core` (the key space names its channels)."""
