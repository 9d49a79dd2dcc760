"""The worked example's KUKA LBR iiwa 14 R820: its URDF against KUKA's numbers and PyBullet's iiwa model."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from asqrl.robots import Chain

ROOT = Path(__file__).parents[2]
URDF = ROOT / "examples/iiwa/iiwa14.urdf"
FLANGE = "iiwa_link_7"


@pytest.fixture(scope="module")
def iiwa():
    return Chain.from_urdf(URDF, tip="cup")


def test_the_urdf_has_kukas_axis_ranges_and_speeds(iiwa):
    assert iiwa.dof == 7 and iiwa.joint_names == tuple(f"iiwa_joint_{i}" for i in range(1, 8))
    assert iiwa.link_names[6:] == (FLANGE, "iiwa_gripper", "cup")
    ranges = np.radians([170, 120, 170, 120, 170, 120, 175])
    assert np.allclose(iiwa.upper, ranges, rtol=0, atol=1e-4) and np.allclose(iiwa.lower, -ranges, rtol=0, atol=1e-4)
    speeds = np.radians([85, 85, 100, 75, 130, 135, 135])  # the iiwa 14 R820's, °/s
    assert np.allclose(iiwa.velocity, speeds, rtol=0, atol=1e-4)


def test_the_flange_matches_pybullets_iiwa_14(iiwa):
    """PyBullet's last frame, lbr_iiwa_link_7, sits on A7 0.081 m past A6; KUKA's flange is 0.126 m past A6.

    Both models turn every joint the same way from the same stretched-up zero and their last frames
    are parallel, so the flange is PyBullet's link 7 moved 0.045 m along its own z, nothing else.
    """
    pybullet_data = pytest.importorskip("pybullet_data")
    kuka = Chain.from_urdf(f"{pybullet_data.getDataPath()}/kuka_iiwa/model.urdf", tip="lbr_iiwa_link_7")
    assert np.allclose(kuka.upper, iiwa.upper) and np.allclose(kuka.lower, iiwa.lower)  # same ranges, to 1e-11
    q = iiwa.random_configurations(20, np.random.default_rng(0))
    (a, ra), (b, rb) = iiwa.forward_kinematics(q), kuka.forward_kinematics(q)
    flange, rotation = a[:, iiwa.link_index(FLANGE)], ra[:, iiwa.link_index(FLANGE)]
    assert np.abs(flange - (b[:, -1] + 0.045 * rb[:, -1, :, 2])).max() < 1e-6
    assert np.abs(rotation - rb[:, -1]).max() < 1e-6
    assert np.abs(flange - b[:, -1]).max() > 0.04  # the offset is there, not absorbed somewhere else


def test_at_zero_the_arm_points_straight_up_and_the_cup_hangs_below_the_flange(iiwa):
    pos, rot = iiwa.forward_kinematics(np.zeros((1, 7)))
    flange = iiwa.link_index(FLANGE)
    assert np.allclose(pos[0, flange], [0, 0, 0.36 + 0.42 + 0.40 + 0.126], atol=1e-12)
    assert np.allclose(rot[0, flange], np.eye(3), atol=1e-12)
    assert np.allclose(pos[0, -1], [0, 0, 1.306 + 0.15], atol=1e-12)
    assert np.allclose(rot[0, -1], np.diag([1.0, -1.0, -1.0]), atol=1e-12)  # turned by π about x


def test_the_cup_is_upright_whenever_the_flange_points_down(iiwa):
    q = iiwa.random_configurations(200, np.random.default_rng(1))
    pos, rot = iiwa.forward_kinematics(q)
    flange = iiwa.link_index(FLANGE)
    assert np.allclose(rot[:, -1], rot[:, flange] @ np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    assert np.allclose(pos[:, -1], pos[:, flange] + 0.15 * rot[:, flange, :, 2], atol=1e-12)


def test_the_cup_can_be_held_upright_over_a_table(iiwa):
    rng = np.random.default_rng(2)
    points = rng.uniform([0.4, -0.35, -0.05], [0.75, 0.35, 0.3], size=(200, 3))
    reached = np.zeros(len(points), bool)
    for _ in range(4):  # random starts, as the arm pool tries them
        q, err = iiwa.inverse_kinematics(points, iiwa.random_configurations(len(points), rng),
                                         axis=2, direction=[0, 0, 1], iterations=80)
        up = iiwa.forward_kinematics(q)[1][:, -1, :, 2]
        reached |= (err < 0.01) & (up[:, 2] > np.cos(np.radians(2))) & iiwa.within_limits(q)
    assert reached.mean() >= 0.98


def test_the_generator_writes_the_committed_file_byte_for_byte(tmp_path):
    out = tmp_path / "iiwa.urdf"
    subprocess.run([sys.executable, str(ROOT / "tools/make_iiwa_urdf.py"), str(out)], check=True, capture_output=True)
    assert out.read_bytes() == URDF.read_bytes()
