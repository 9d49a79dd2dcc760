"""URDF chains against PyBullet, which reads the same files (its data package ships the Panda and the iiwa)."""

import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.envs.arm.scene import package_asset
from asqrl.robots import Chain

JACO_URDF = package_asset("jaco", "j2s7s300.urdf")

pybullet = pytest.importorskip("pybullet")
pybullet_data = pytest.importorskip("pybullet_data")
DATA = pybullet_data.getDataPath()

# a chain with every joint kind, tilted axes and fixed joints in the middle (the prismatic axis is written
# unit length: the URDF spec asks for it, we normalise any axis, and PyBullet slides along it unnormalised)
ODD_URDF = """<?xml version="1.0"?>
<robot name="odd">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="e"/><link name="f"/>
  <joint name="spin" type="continuous"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 -0.2 0.1"/><axis xyz="0 1 1"/></joint>
  <joint name="weld" type="fixed"><parent link="a"/><child link="b"/><origin xyz="0 0.05 0.1" rpy="1.2 0 0.4"/></joint>
  <joint name="slide" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="0 0 0.1"/><axis xyz="0.6666666666666666 -0.6666666666666666 0.3333333333333333"/>
    <limit lower="-0.1" upper="0.3" effort="1" velocity="0.5"/></joint>
  <joint name="elbow" type="revolute"><parent link="c"/><child link="d"/>
    <origin xyz="0.2 0 0" rpy="0 1.5707963 0"/><axis xyz="0 0 -1"/><limit lower="-2" upper="2" effort="1" velocity="2"/></joint>
  <joint name="weld2" type="fixed"><parent link="d"/><child link="e"/><origin xyz="0.1 0.1 0" rpy="0 0 -0.7"/></joint>
  <joint name="wrist" type="revolute"><parent link="e"/><child link="f"/>
    <origin xyz="0 0 0.05" rpy="-0.4 0.9 0.2"/><axis xyz="0.3 0.4 -0.2"/><limit lower="-1" upper="3" effort="1" velocity="3"/></joint>
</robot>
"""


def bullet_frames(path, chain, q):
    """URDF link frames of the chain's links from PyBullet, one configuration at a time."""
    client = pybullet.connect(pybullet.DIRECT)
    try:
        body = pybullet.loadURDF(str(path), useFixedBase=True, physicsClientId=client)
        info = [pybullet.getJointInfo(body, i, physicsClientId=client)
                for i in range(pybullet.getNumJoints(body, physicsClientId=client))]
        joint = {row[1].decode(): row[0] for row in info}
        link = {row[12].decode(): row[0] for row in info}
        pos = np.empty((len(q), len(chain.link_names), 3))
        rot = np.empty((len(q), len(chain.link_names), 3, 3))
        for n, values in enumerate(q):
            for name, value in zip(chain.joint_names, values):
                pybullet.resetJointState(body, joint[name], value, physicsClientId=client)
            for k, name in enumerate(chain.link_names):
                state = pybullet.getLinkState(body, link[name], computeForwardKinematics=True,
                                              physicsClientId=client)
                pos[n, k] = state[4]  # the URDF link frame, not the inertial frame (state[0])
                rot[n, k] = np.reshape(pybullet.getMatrixFromQuaternion(state[5]), (3, 3))
        return pos, rot
    finally:
        pybullet.disconnect(client)


def random_q(chain, n, seed=0):
    low = np.where(np.isfinite(chain.lower), chain.lower, -np.pi)
    high = np.where(np.isfinite(chain.upper), chain.upper, np.pi)
    return np.random.default_rng(seed).uniform(low, high, size=(n, chain.dof))


@pytest.fixture(scope="module")
def odd_urdf(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "odd.urdf"
    path.write_text(ODD_URDF)
    return path


CASES = {
    "panda to a finger (fixed joints mid-chain, a prismatic finger)": (f"{DATA}/franka_panda/panda.urdf",
                                                                       "panda_leftfinger"),
    "panda to its grasp target": (f"{DATA}/franka_panda/panda.urdf", "panda_grasptarget"),
    "kuka iiwa": (f"{DATA}/kuka_iiwa/model.urdf", None),
    "jaco (ours)": (str(JACO_URDF), None),
}


@pytest.mark.parametrize("case", list(CASES))
def test_forward_kinematics_matches_pybullet(case):
    path, tip = CASES[case]
    chain = Chain.from_urdf(path, tip)
    q = random_q(chain, 40)
    pos, rot = chain.forward_kinematics(q)
    ref_pos, ref_rot = bullet_frames(path, chain, q)
    assert np.abs(pos - ref_pos).max() < 1e-6 and np.abs(rot - ref_rot).max() < 1e-6


def test_every_joint_kind_and_tilted_axes_match_pybullet(odd_urdf):
    chain = Chain.from_urdf(odd_urdf)
    assert chain.joint_names == ("spin", "slide", "elbow", "wrist")
    assert chain.link_names == ("a", "b", "c", "d", "e", "f")
    q = random_q(chain, 40, seed=1)
    pos, rot = chain.forward_kinematics(q)
    ref_pos, ref_rot = bullet_frames(odd_urdf, chain, q)
    assert np.abs(pos - ref_pos).max() < 1e-6 and np.abs(rot - ref_rot).max() < 1e-6


def test_panda_structure_and_limits():
    chain = Chain.from_urdf(f"{DATA}/franka_panda/panda.urdf", "panda_hand")
    assert chain.dof == 7 and chain.link_names[-2:] == ("panda_link8", "panda_hand")
    assert chain.lower[3] == -3.1416 and chain.upper[3] == 0.0 and chain.velocity[0] == 2.175
    with pytest.raises(AsqError, match="branches into 3 leaves"):
        Chain.from_urdf(f"{DATA}/franka_panda/panda.urdf")


def test_batched_ik_reaches_targets_within_limits_with_an_axis_constraint():
    chain = Chain.from_urdf(f"{DATA}/franka_panda/panda.urdf", "panda_hand")
    rng = np.random.default_rng(3)
    goal_q = random_q(chain, 60, seed=3)
    targets = chain.forward_kinematics(goal_q)[0][:, -1]
    start = np.clip(goal_q + rng.normal(scale=0.4, size=goal_q.shape), chain.lower, chain.upper)
    q, err = chain.inverse_kinematics(targets, start, iterations=200)
    assert np.median(err) < 1e-4 and np.mean(err < 1e-3) > 0.9
    assert chain.within_limits(q).all()
    # "cup upright": the hand's z axis pointing down (the Panda's hand points along its z)
    reach = np.column_stack([rng.uniform(0.3, 0.6, 60), rng.uniform(-0.3, 0.3, 60), rng.uniform(0.2, 0.5, 60)])
    home = np.tile([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8], (60, 1))
    q, err = chain.inverse_kinematics(reach, home, axis=2, direction=np.array([0.0, 0.0, -1.0]), iterations=300)
    down = chain.forward_kinematics(q)[1][:, -1, :, 2] @ np.array([0.0, 0.0, -1.0])
    ok = err < 0.01
    assert ok.mean() > 0.8 and np.all(down[ok] > 0.99) and chain.within_limits(q).all()


BAD = {
    "not xml": ("<robot", "not valid XML"),
    "not a robot": ("<model/>", "not <robot>"),
    "unknown joint type": ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="ball">'
                           '<parent link="a"/><child link="b"/></joint></robot>', "type 'ball'"),
    "revolute without limits": ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute">'
                                '<parent link="a"/><child link="b"/></joint></robot>', "needs a <limit>"),
    "bad origin": ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="fixed">'
                   '<parent link="a"/><child link="b"/><origin xyz="0 x 0"/></joint></robot>', "not a list of numbers"),
    "missing link": ('<robot name="r"><link name="a"/><joint name="j" type="fixed">'
                     '<parent link="a"/><child link="b"/></joint></robot>', "do not exist: b"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_urdfs_are_one_line_errors(tmp_path, case):
    text, message = BAD[case]
    path = tmp_path / "bad.urdf"
    path.write_text(text)
    with pytest.raises(AsqError, match=message):
        Chain.from_urdf(path)


def test_unknown_tip_and_missing_file(tmp_path):
    with pytest.raises(AsqError, match="has no link 'hand'"):
        Chain.from_urdf(JACO_URDF, tip="hand")
    with pytest.raises(AsqError, match="does not exist"):
        Chain.from_urdf(tmp_path / "none.urdf")


def test_the_jacobian_is_the_derivative_of_forward_kinematics(odd_urdf):
    chain = Chain.from_urdf(odd_urdf)
    q = random_q(chain, 3, seed=2)
    jac, pos, _ = chain.jacobian(q, link="d")
    index = chain.link_index("d")
    h = 1e-6
    for j in range(chain.dof):
        step = np.zeros(chain.dof)
        step[j] = h
        moved = (chain.forward_kinematics(q + step)[0] - chain.forward_kinematics(q - step)[0])[:, index] / (2 * h)
        assert np.allclose(jac[:, :3, j], moved, atol=1e-7)
    assert np.all(jac[:, :, chain.joint_names.index("wrist")] == 0)  # the wrist lies beyond link d


def test_ik_reaches_targets_on_a_chain_with_tilted_axes(odd_urdf):
    chain = Chain.from_urdf(odd_urdf)
    goal = random_q(chain, 40, seed=4)
    targets = chain.forward_kinematics(goal)[0][:, -1]
    start = np.clip(goal + np.random.default_rng(4).normal(scale=0.2, size=goal.shape),
                    np.where(np.isfinite(chain.lower), chain.lower, -9), np.where(np.isfinite(chain.upper), chain.upper, 9))
    q, err = chain.inverse_kinematics(targets, start, iterations=200)
    assert np.median(err) < 1e-5 and chain.within_limits(q).all()
