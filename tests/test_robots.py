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


# -- tracking a dragged point (Chain.track) against inverse_kinematics as the plain reference ------------------
FR3 = package_asset("franka", "fr3.urdf")


@pytest.fixture(scope="module")
def fr3():
    return Chain.from_urdf(FR3, "cup")


def inside(chain, n, seed, margin=0.4):
    """Configurations at least ``margin`` rad inside every limit (where inverse_kinematics wraps no joint)."""
    rng = np.random.default_rng(seed)
    return rng.uniform(chain.lower + margin, chain.upper - margin, size=(n, chain.dof))


def nearby_targets(chain, q, scale, seed):
    """The cup's position and up axis at configurations a random ``scale`` rad away from ``q``."""
    goal = np.clip(q + np.random.default_rng(seed).normal(scale=scale, size=q.shape), chain.lower, chain.upper)
    pos, rot = chain.forward_kinematics(goal)
    return pos[:, -1], rot[:, -1, :, 2]


def reference_converged(chain, q, targets, aim, iterations, tolerance=1e-3, alignment=np.radians(0.5)):
    """inverse_kinematics run for ``iterations``: is each row within both tolerances?"""
    out, err = chain.inverse_kinematics(targets, q, axis=2, direction=aim, iterations=iterations)
    up = chain.forward_kinematics(out)[1][:, -1, :, 2]
    angle = np.arctan2(np.linalg.norm(np.cross(up, aim), axis=1), np.einsum("ij,ij->i", up, aim))
    return (err <= tolerance) & (angle <= alignment)


def test_track_takes_the_same_steps_as_inverse_kinematics(fr3):
    q = inside(fr3, 30, seed=5)
    targets, aim = nearby_targets(fr3, q, 0.05, seed=5)
    for n in (1, 3, 10):
        reference, _ = fr3.inverse_kinematics(targets, q, axis=2, direction=aim, iterations=n)
        # no early exit and no bound: the very same damped least squares iterates
        out = fr3.track(q, targets, aim, tolerance=0.0, alignment=0.0, max_iterations=n, max_travel=np.inf,
                        min_step=0.0)
        assert np.abs(out.q - reference).max() < 1e-9 and np.all(out.iterations == n)


def test_track_stops_at_the_first_iterate_within_tolerance_and_agrees_with_the_converged_reference(fr3):
    q = inside(fr3, 40, seed=6)
    targets, aim = nearby_targets(fr3, q, 0.03, seed=6)
    out = fr3.track(q, targets, aim)
    assert out.converged.all() and np.all(out.error <= 1e-3) and np.all(out.tilt <= np.radians(0.5))
    assert out.iterations.max() <= 3  # a small move converges in a step or two
    for n in np.unique(out.iterations):  # never more iterations than needed: one fewer was not yet there
        rows = out.iterations == n
        assert reference_converged(fr3, q[rows], targets[rows], aim[rows], n).all()
        if n > 0:
            assert not reference_converged(fr3, q[rows], targets[rows], aim[rows], n - 1).any()
    reference, err = fr3.inverse_kinematics(targets, q, axis=2, direction=aim, iterations=100)
    assert np.all(err < 1e-6)
    assert np.abs(out.q - reference).max() < 0.05  # the same solution, short of the last millimetre and half degree
    tight = fr3.track(q, targets, aim, tolerance=1e-7, alignment=1e-7, max_iterations=100, min_step=0.0)
    assert tight.converged.all() and np.abs(tight.q - reference).max() < 1e-4  # asked for it: the same to 1e-4 rad
    pos, rot = fr3.forward_kinematics(out.q)
    assert np.allclose(np.linalg.norm(pos[:, -1] - targets, axis=1), out.error)


def test_track_from_the_target_takes_no_step(fr3):
    q = inside(fr3, 4, seed=7)
    pos, rot = fr3.forward_kinematics(q)
    out = fr3.track(q, pos[:, -1], rot[:, -1, :, 2])
    assert np.all(out.iterations == 0) and np.array_equal(out.q, q) and out.converged.all()
    one = fr3.track(q[0], pos[0, -1])  # a single pose, no direction
    assert one.q.shape == (fr3.dof,) and one.error.shape == () and int(one.iterations) == 0


def test_track_out_of_reach_is_bounded_never_worse_and_stops_each_row_on_its_own(fr3):
    q = inside(fr3, 12, seed=8)
    targets, aim = nearby_targets(fr3, q, 0.02, seed=8)
    far = np.arange(12) % 3 == 0
    targets[far] = targets[far] * 4.0  # metres beyond the arm's reach
    start_pos, start_rot = fr3.forward_kinematics(q)

    def cost(pos, rot):
        return (np.sum((targets - pos[:, -1]) ** 2, axis=1) + 0.3**2 * np.sum((aim - rot[:, -1, :, 2]) ** 2, axis=1))

    out = fr3.track(q, targets, aim, max_iterations=6, max_travel=0.4)
    assert not out.converged[far].any() and out.converged[~far].all()
    assert np.all(out.iterations[far] <= 6) and np.all(out.iterations[~far] <= 2)
    assert np.all(cost(*fr3.forward_kinematics(out.q)) <= cost(start_pos, start_rot) + 1e-12)
    assert fr3.within_limits(out.q).all() and np.abs(out.q - q).max() <= 0.4 + 1e-12
    # the old loop for a target out of reach: 6 rounds of 25 iterations, and it still is not there
    _, err = fr3.inverse_kinematics(targets[far], q[far], axis=2, direction=aim[far], iterations=150)
    assert np.all(err > 1e-3)


def test_track_clips_at_a_limit_where_inverse_kinematics_wraps_the_joint_across_its_range(fr3):
    q = inside(fr3, 1, seed=9)[0]
    q[3] = fr3.lower[3] + 0.01  # the elbow folded to its limit (-3.04 rad, its window starts at -pi)...
    goal = q.copy()
    goal[3] -= 0.4  # ...and asked to fold on past it
    pos, rot = fr3.forward_kinematics(goal)
    out = fr3.track(q, pos[-1], rot[-1, :, 2], max_iterations=8)
    assert fr3.within_limits(out.q) and out.q[3] == pytest.approx(fr3.lower[3])  # held at the limit
    assert np.abs(out.q - q).max() <= 0.5 + 1e-12  # no jump
    wrapped, _ = fr3.inverse_kinematics(pos[-1][None], q[None], axis=2, direction=rot[-1, :, 2], iterations=8)
    assert wrapped[0, 3] > -1.0  # the reference wraps the elbow round to the other end of its range


def test_track_bad_input_is_one_line_errors(fr3):
    q = inside(fr3, 2, seed=10)
    with pytest.raises(AsqError, match="direction must not be zero"):
        fr3.track(q, [0.4, 0.0, 0.3], [0.0, 0.0, 0.0])
    with pytest.raises(AsqError, match="position must be"):
        fr3.track(q, np.zeros((3, 3)))
    with pytest.raises(AsqError, match="NaN"):
        fr3.track(q, [np.nan, 0.0, 0.3])
    with pytest.raises(AsqError, match="axis must be"):
        fr3.track(q, [0.4, 0.0, 0.3], [0.0, 0.0, 1.0], axis=3)


@pytest.mark.parametrize("case", [*CASES, "odd"])
def test_forward_kinematics_of_a_few_poses_matches_the_batched_path(case, odd_urdf):
    import asqrl.robots as robots

    path, tip = CASES[case] if case != "odd" else (odd_urdf, None)
    chain = Chain.from_urdf(path, tip)
    q = random_q(chain, robots.SMALL_BATCH + 8, seed=11)
    pos, rot = chain.forward_kinematics(q)  # the column blocks
    for n in (1, 5, robots.SMALL_BATCH):
        few_pos, few_rot = chain._few_frames(q[:n])  # what Chain.track takes for a few poses
        assert few_pos.shape == (n, *pos.shape[1:]) and few_rot.shape == (n, *rot.shape[1:])
        assert np.abs(few_pos - pos[:n]).max() < 1e-12
        assert np.abs(few_rot - rot[:n]).max() < 1e-12
    tip_pos, tip_rot = chain.tip_pose(q[3])  # one pose's tip, as the dragged arm takes it
    assert tip_pos.shape == (3,) and tip_rot.shape == (3, 3)
    assert np.abs(tip_pos - pos[3, -1]).max() < 1e-12 and np.abs(tip_rot - rot[3, -1]).max() < 1e-12


@pytest.mark.parametrize("case", list(CASES))
def test_forward_kinematics_has_the_same_bits_whatever_the_batch(case):
    """A pool's features, a recording's and a simulated demonstration's come from the same configurations in
    batches of every size: one row's frames must not depend on the rows beside it (a study's served rewards are
    checked against the analysis's pool by a hash of its features)."""
    path, tip = CASES[case]
    chain = Chain.from_urdf(path, tip)
    q = random_q(chain, 80, seed=12)
    pos, rot = chain.forward_kinematics(q)
    for begin, end in ((0, 1), (3, 8), (0, 40)):
        part_pos, part_rot = chain.forward_kinematics(q[begin:end])
        assert np.array_equal(part_pos, pos[begin:end]) and np.array_equal(part_rot, rot[begin:end])


@pytest.mark.parametrize("urdf", [FR3, JACO_URDF], ids=["fr3", "jaco (continuous joints)"])
def test_joint_poses_match_yourdfpy(urdf):
    yourdfpy = pytest.importorskip("yourdfpy")
    from asqrl.robots import JointPoses

    model = yourdfpy.URDF.load(urdf, load_meshes=False, build_scene_graph=True)
    poses = JointPoses.from_urdf(urdf, model.actuated_joint_names)
    assert poses.names == tuple(model.joint_map)
    q = random_q(Chain.from_urdf(urdf), 5, seed=12)
    wxyz, xyz = poses(q)
    assert wxyz.shape == (5, len(model.joint_map), 4) and np.allclose(np.linalg.norm(wxyz, axis=-1), 1.0)
    for k in range(len(q)):
        model.update_cfg(q[k])
        for j, joint in enumerate(model.joint_map.values()):
            reference = model.get_transform(joint.child, joint.parent)
            w, (x, y, z) = wxyz[k, j, 0], wxyz[k, j, 1:]
            rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                                 [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                                 [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
            assert np.abs(rotation - reference[:3, :3]).max() < 1e-9
            assert np.abs(xyz[k, j] - reference[:3, 3]).max() < 1e-9
    assert np.abs(wxyz[0] - wxyz[1]).max() > 0.1  # the poses do move with q


def test_joint_poses_of_every_joint_kind_and_their_refusals(odd_urdf):
    from asqrl.robots import JointPoses

    chain = Chain.from_urdf(odd_urdf)
    poses = JointPoses.from_urdf(odd_urdf, chain.joint_names)
    q = random_q(chain, 6, seed=13)
    wxyz, xyz = poses(q)
    pos, rot = chain.forward_kinematics(q)  # chaining the joints' own transforms gives the chain's FK
    world_p, world_r = np.zeros((6, 3)), np.broadcast_to(np.eye(3), (6, 3, 3))
    for j in range(len(chain.joints)):
        w, x, y, z = np.moveaxis(wxyz[:, j], -1, 0)
        local = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                          np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                          np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)
        world_p = world_p + np.einsum("nij,nj->ni", world_r, xyz[:, j])
        world_r = world_r @ local
        assert np.abs(world_p - pos[:, j]).max() < 1e-9 and np.abs(world_r - rot[:, j]).max() < 1e-9
    kinds = [j.kind for j in chain.joints]
    assert poses.turning == tuple(k for k, kind in enumerate(kinds) if kind in ("revolute", "continuous"))
    assert poses.sliding == (kinds.index("prismatic"),)
    with pytest.raises(AsqError, match="mimic joints"):
        JointPoses.from_urdf(f"{DATA}/franka_panda/panda.urdf", ["panda_joint1"])
    with pytest.raises(AsqError, match="no joint named wrong"):
        JointPoses.from_urdf(odd_urdf, ["wrong"])
    with pytest.raises(AsqError, match=r"must be \(\.\.\., 4\)"):
        poses(np.zeros(3))


def test_track_called_again_from_where_it_ended_reuses_those_frames_and_answers_the_same(fr3, monkeypatch):
    q = inside(fr3, 1, seed=14)[0]
    targets, aim = nearby_targets(fr3, np.tile(q, (5, 1)), 0.01, seed=14)  # a short drag, five updates
    fresh = Chain.from_urdf(FR3, "cup")
    calls = []
    evaluate = Chain._joint_axes
    monkeypatch.setattr(Chain, "_joint_axes", lambda self, q, few=False: calls.append(len(q)) or evaluate(self, q, few))
    fr3._tracked.clear()
    for k, (target, up) in enumerate(zip(targets, aim)):
        before = len(calls)
        out = fr3.track(q, target, up)
        # from the second update on, the start's frames are known from the last call: one FK a step, no more
        assert len(calls) - before == int(out.iterations) + (k == 0)
        again = Chain.track(fresh, q, target, up)
        fresh._tracked.clear()  # the reference computes every frame
        assert np.array_equal(out.q, again.q) and out.error == again.error and out.iterations == again.iterations
        q = out.q
