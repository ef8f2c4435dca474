"""Measurements over the shells (layer 2): a run's report, its analysis against the cost
model, the benchmark and the calibration of the model's profile. It imports the schema, the
layer-1 packages, `shells` and `peers`."""
