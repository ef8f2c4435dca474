"""Evaluating a schema: plans (nodes laid out in one buffer, run group by group), the compiled
kernels and the arithmetic they compile, operation counts taken from them, the reference
evaluator and plans stored on disk. It imports only `zendyn.schema`'s own modules."""
