"""zendyn.schema: the Lagrange-Euler model of a manipulator as an object schema.

Build a schema from a robot, evaluate it in process, and check it against Pinocchio::

    robot = load_robot("ur5")
    schema = build_schema(robot)
    dyn = Evaluator(schema)(q, dq, ddq)        # batched: (ticks, n)

The bottom layer (docs/architecture.md): it imports no other zendyn package, and every
other one may import it. Its errors (`errors`) are the project's only exceptions module.

Its packages: `model` (the robot, the node kinds of levels 0-IV, the builder), `compute`
(plans, kernels, the reference evaluator) and `analysis` (parallelism, summaries, Pinocchio's
check); beside them `errors`, `notice` and `friction`, the worked example of an extension.

Names load on first use (PEP 562), so a command that needs only the errors (`zendyn
router`) starts without importing Pinocchio and numba.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .lazy import first_use

if TYPE_CHECKING:
    from .analysis.crosscheck import max_rel_diff, pinocchio_dynamics, pinocchio_tau
    from .compute.plan import Plan, constant_values
    from .compute.reference import Dynamics, Evaluator, forward_dynamics, inverse_dynamics
    from .errors import InputError, MalformedPayloadError, RobotError, RunError, ZendynError
    from .model.build import DEFAULT_GRAVITY, Extension, Schema, SchemaBuilder, build_schema
    from .model.nodes import PAPER_LEVELS, Kind, Node, NodeId, Ops, Role
    from .model.robot import BUILTIN_ROBOTS, Robot, load_robot

_WHERE = {
    "model.build": ("DEFAULT_GRAVITY", "Extension", "Schema", "SchemaBuilder", "build_schema"),
    "analysis.crosscheck": ("max_rel_diff", "pinocchio_dynamics", "pinocchio_tau"),
    "errors": ("InputError", "MalformedPayloadError", "RobotError", "RunError", "ZendynError"),
    "model.nodes": ("PAPER_LEVELS", "Kind", "Node", "NodeId", "Ops", "Role"),
    "compute.plan": ("Plan", "constant_values"),
    "compute.reference": ("Dynamics", "Evaluator", "forward_dynamics", "inverse_dynamics"),
    "model.robot": ("BUILTIN_ROBOTS", "Robot", "load_robot"),
}
__getattr__ = first_use(__name__, _WHERE)


__all__ = [
    "BUILTIN_ROBOTS",
    "DEFAULT_GRAVITY",
    "PAPER_LEVELS",
    "Dynamics",
    "Evaluator",
    "Extension",
    "InputError",
    "Kind",
    "MalformedPayloadError",
    "Node",
    "NodeId",
    "Ops",
    "Plan",
    "Robot",
    "RobotError",
    "Role",
    "RunError",
    "Schema",
    "SchemaBuilder",
    "ZendynError",
    "build_schema",
    "constant_values",
    "forward_dynamics",
    "inverse_dynamics",
    "load_robot",
    "max_rel_diff",
    "pinocchio_dynamics",
    "pinocchio_tau",
]
