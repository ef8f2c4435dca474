"""Random robots for tests and benchmarks: URDF text for serial chains and kinematic trees.

Joints are revolute, continuous or prismatic about random unit axes, with random joint
placements (arbitrary rotations), random inertias, and fixed joints whose child links
Pinocchio must merge into their parents.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["KINDS", "random_urdf", "write_urdf"]

KINDS = ("revolute", "continuous", "prismatic")


def _inertia(rng: np.random.Generator) -> str:
    mass = rng.uniform(0.3, 5.0)
    a, b = rng.uniform(0.01, 0.5, 2)
    c = rng.uniform(abs(a - b) + 1e-3, a + b)  # triangle inequality of principal moments
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    I = Q @ np.diag([a, b, c]) @ Q.T * mass / 3
    com = rng.uniform(-0.2, 0.2, 3)
    return (
        f'<inertial><origin xyz="{com[0]} {com[1]} {com[2]}" rpy="0 0 0"/>'
        f'<mass value="{mass}"/><inertia ixx="{I[0, 0]}" ixy="{I[0, 1]}" ixz="{I[0, 2]}" '
        f'iyy="{I[1, 1]}" iyz="{I[1, 2]}" izz="{I[2, 2]}"/></inertial>'
    )


def _origin(rng: np.random.Generator) -> str:
    xyz, rpy = rng.uniform(-0.4, 0.4, 3), rng.uniform(-np.pi, np.pi, 3)
    return f'<origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}" rpy="{rpy[0]} {rpy[1]} {rpy[2]}"/>'


def random_urdf(
    n: int,
    seed: int,
    kinds: tuple[str, ...] = KINDS,
    tree: bool = False,
    fixed: bool = True,
) -> str:
    """URDF text of n movable joints; `tree` attaches each link to a random earlier one."""
    rng = np.random.default_rng(seed)
    links = ['<link name="base"/>']
    joints = []
    parents = ["base"]
    for k in range(1, n + 1):
        kind = kinds[rng.integers(len(kinds))]
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        if rng.random() < 0.3:  # an aligned axis now and then, as most URDFs have
            axis = np.eye(3)[rng.integers(3)] * rng.choice([-1.0, 1.0])
        parent = parents[rng.integers(len(parents))] if tree else parents[-1]
        limit = '<limit lower="-2" upper="2" effort="100" velocity="3"/>'
        joints.append(
            f'<joint name="j{k}" type="{kind}"><parent link="{parent}"/><child link="l{k}"/>'
            f'{_origin(rng)}<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
            f"{'' if kind == 'continuous' else limit}</joint>"
        )
        links.append(f'<link name="l{k}">{_inertia(rng)}</link>')
        parents.append(f"l{k}")
        if fixed and rng.random() < 0.3:  # a rigidly attached body, merged by Pinocchio
            links.append(f'<link name="f{k}">{_inertia(rng)}</link>')
            joints.append(
                f'<joint name="fix{k}" type="fixed"><parent link="l{k}"/>'
                f'<child link="f{k}"/>{_origin(rng)}</joint>'
            )
            if rng.random() < 0.5:
                parents[-1] = f"f{k}"
    return f'<robot name="random{n}_{seed}">{"".join(links)}{"".join(joints)}</robot>'


def write_urdf(folder: Path, name: str, text: str) -> Path:
    """Write URDF text to folder/name.urdf and return the path."""
    path = folder / f"{name}.urdf"
    path.write_text(text)
    return path
