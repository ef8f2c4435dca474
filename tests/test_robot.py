"""Loading robots: built-in names, URDF paths, and every refusal with a one-line error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from zendyn.schema import BUILTIN_ROBOTS, RobotError, load_robot
from zendyn.schema.model.robot import builtin_robot_path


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


def _mimic_chain(tmp_path: Path, follows: str, extra: str = "") -> Path:
    """Three links, j2 mimicking `follows` (2 j1 + 0.3), and `extra` joints to link d."""
    limit = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
    links = "".join(LINK.format(n=n) for n in ("abcd" if extra else "abc"))
    return _urdf(tmp_path, (
        f'<robot name="m">{links}'
        f'<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>{limit}</joint>'
        f'<joint name="j2" type="prismatic"><parent link="b"/><child link="c"/><axis xyz="1 0 0"/>{limit}'
        f'<mimic joint="{follows}" multiplier="2" offset="0.3"/></joint>{extra}</robot>'
    ))  # fmt: skip


def test_a_mimic_joint_is_a_link_driven_by_the_joint_it_follows(tmp_path: Path) -> None:
    robot = load_robot(_mimic_chain(tmp_path, "j1"))
    assert (robot.n, robot.links, robot.coordinates, robot.mimic) == (1, 2, ("j1",), (2,))
    assert robot.joint_names == ("j1", "j2") and robot.prismatic.tolist() == [False, True]
    assert robot.joint_values(np.array([0.5])).tolist() == [0.5, 1.3]  # 2 * 0.5 + 0.3
    assert np.allclose(robot.axes[1], [1, 0, 0])  # the unit axis: the multiplier apart


@pytest.mark.parametrize(
    ("follows", "extra", "why"),
    [
        ("j9", "", "mimic joint 'j2' follows 'j9', which is not a movable joint of the URDF"),
        ("j1", '<joint name="j3" type="revolute"><parent link="c"/><child link="d"/>'
         '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>'
         '<mimic joint="j2"/></joint>',
         "mimic joint 'j3' follows 'j2', itself a mimic joint"),
    ],
)  # fmt: skip
def test_a_mimic_joint_pinocchio_cannot_build_is_refused_in_one_line(
    tmp_path: Path, follows: str, extra: str, why: str, capfd: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(RobotError, match=f"unsupported URDF .*: {why}") as refused:
        load_robot(_mimic_chain(tmp_path, follows, extra))
    assert "\n" not in str(refused.value) and capfd.readouterr().err == ""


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
