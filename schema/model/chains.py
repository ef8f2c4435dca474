"""Random robots for tests and benchmarks: URDF text for serial chains and kinematic trees.

Joints are revolute, continuous or prismatic about random unit axes, with random joint
placements (arbitrary rotations), random inertias, fixed joints whose child links
Pinocchio must merge into their parents and, on request, mimic joints (each following an
ancestor's or an earlier sibling's joint, which Pinocchio places before it).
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
    mimic: float = 0.0,
) -> str:
    """URDF text of n movable joints; `tree` attaches each link to a random earlier one;
    `mimic` is the chance that a joint (not the first) mimics one placed before it."""
    rng = np.random.default_rng(seed)
    links = ['<link name="base"/>']
    joints = []
    parents = ["base"]
    path: dict[str, list[int]] = {"base": []}  # link -> the movable joints from the base to it
    children: dict[str, list[int]] = {}  # link -> its movable joints so far
    mimics: set[int] = set()  # Pinocchio follows independent joints only
    kinds_of: dict[int, str] = {}
    for k in range(1, n + 1):
        kind = kinds[rng.integers(len(kinds))]
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        if rng.random() < 0.3:  # an aligned axis now and then, as most URDFs have
            axis = np.eye(3)[rng.integers(3)] * rng.choice([-1.0, 1.0])
        parent = parents[rng.integers(len(parents))] if tree else parents[-1]
        limit = '<limit lower="-2" upper="2" effort="100" velocity="3"/>'
        before = [  # a continuous joint's (cos, sin) follows only another's
            j for j in path[parent] + children.get(parent, [])
            if j not in mimics and (kinds_of[j] == "continuous") == (kind == "continuous")
        ]  # fmt: skip
        follows = ""
        if before and rng.random() < mimic:
            mimics.add(k)
            g, o = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 2.0), rng.uniform(-0.5, 0.5)
            j = before[rng.integers(len(before))]
            follows = f'<mimic joint="j{j}" multiplier="{g}" offset="{o}"/>'
        joints.append(
            f'<joint name="j{k}" type="{kind}"><parent link="{parent}"/><child link="l{k}"/>'
            f'{_origin(rng)}<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
            f"{'' if kind == 'continuous' else limit}{follows}</joint>"
        )
        links.append(f'<link name="l{k}">{_inertia(rng)}</link>')
        parents.append(f"l{k}")
        kinds_of[k] = kind
        path[f"l{k}"] = [*path[parent], k]
        children.setdefault(parent, []).append(k)
        if fixed and rng.random() < 0.3:  # a rigidly attached body, merged by Pinocchio
            links.append(f'<link name="f{k}">{_inertia(rng)}</link>')
            joints.append(
                f'<joint name="fix{k}" type="fixed"><parent link="l{k}"/>'
                f'<child link="f{k}"/>{_origin(rng)}</joint>'
            )
            if rng.random() < 0.5:
                parents[-1] = f"f{k}"
                path[f"f{k}"] = path[f"l{k}"]
    return f'<robot name="random{n}_{seed}">{"".join(links)}{"".join(joints)}</robot>'


def write_urdf(folder: Path, name: str, text: str) -> Path:
    """Write URDF text to folder/name.urdf and return the path."""
    path = folder / f"{name}.urdf"
    path.write_text(text)
    return path
