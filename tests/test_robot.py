"""Loading robots: built-in names, URDF paths, and every refusal with a one-line error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from zendyn.schema import BUILTIN_ROBOTS, RobotError, load_robot
from zendyn.schema.robot import builtin_robot_path


@pytest.mark.parametrize("name", sorted(BUILTIN_ROBOTS))
def test_builtin_robots_load_with_one_coordinate_per_joint(name: str) -> None:
    robot = load_robot(name)
    assert robot.n == robot.model.nv
    assert len(robot.joint_names) == robot.n
    assert np.allclose(np.linalg.norm(robot.axes, axis=1), 1.0)


def test_panda_is_the_arm_with_fingers_locked() -> None:
    robot = load_robot("panda")
    assert robot.n == 7
    assert not any("finger" in j for j in robot.joint_names)


def test_continuous_joints_are_one_angle() -> None:
    robot = load_robot("kinova")
    assert robot.model.nq == 9 and robot.n == 6  # three continuous joints: (cos, sin) each
    qp = robot.pin_configuration(np.full(6, 0.3))
    assert qp.shape == (9,)


def test_path_and_name_agree() -> None:
    by_path = load_robot(builtin_robot_path("ur5"))
    assert by_path.n == 6 and by_path.joint_names == load_robot("ur5").joint_names


def _urdf(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "r.urdf"
    path.write_text(body)
    return path


LINK = (
    '<link name="{n}"><inertial><mass value="1"/>'
    '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>'
)


def _two_links(joint: str) -> str:
    return f'<robot name="x">{LINK.format(n="a")}{LINK.format(n="b")}{joint}</robot>'


@pytest.mark.parametrize(
    ("joint", "kind"),
    [
        ('<joint name="fly" type="floating"><parent link="a"/><child link="b"/>'
         '</joint>', "FreeFlyer"),
        ('<joint name="pl" type="planar"><parent link="a"/><child link="b"/>'
         '<axis xyz="0 0 1"/></joint>', "Planar"),
    ],
)  # fmt: skip
def test_unsupported_joint_is_refused_by_name_and_type(
    tmp_path: Path, joint: str, kind: str
) -> None:
    with pytest.raises(RobotError, match=rf"unsupported joint '\w+' of type {kind}"):
        load_robot(_urdf(tmp_path, _two_links(joint)))


def test_mimic_joint_is_refused(tmp_path: Path) -> None:
    body = (
        f'<robot name="m">{LINK.format(n="a")}{LINK.format(n="b")}{LINK.format(n="c")}'
        '<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
        '<joint name="j2" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/><mimic joint="j1"/></joint></robot>'
    )
    with pytest.raises(RobotError, match="unsupported joint 'j2' of type mimic"):
        load_robot(_urdf(tmp_path, body))


def test_missing_and_malformed_urdf(tmp_path: Path) -> None:
    with pytest.raises(RobotError, match="URDF file not found"):
        load_robot(tmp_path / "nope.urdf")
    with pytest.raises(RobotError, match=r"malformed URDF .*line 1"):
        load_robot(_urdf(tmp_path, "<robot><link name='a'></robot>"))
    with pytest.raises(RobotError, match="expected <robot>"):
        load_robot(_urdf(tmp_path, "<html/>"))


def test_unknown_name_lists_the_builtins() -> None:
    with pytest.raises(RobotError, match=r"unknown robot 'ur6'.*ur5"):
        load_robot("ur6")


def test_fixed_joint_inertia_is_merged_as_pinocchio_merges_it(random_robot) -> None:
    robot = random_robot(6, seed=3, fixed=True)
    for k in range(1, robot.n + 1):
        assert robot.mass[k - 1] == pytest.approx(robot.model.inertias[k].mass)
    total = sum(i.mass for i in robot.model.inertias)
    assert robot.mass.sum() == pytest.approx(total)
    assert isinstance(robot.model, pin.Model)
