import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from asqrl.demonstrators import SimulatedHuman
from asqrl.detection import detect
from asqrl.envs import get_environment
from asqrl.envs.arm.pool import N_WAYPOINTS, deformation_basis, perturb, straight_paths
from asqrl.envs.arm.scene import package_asset
from asqrl.envs.jaco import STATE_DIM, TASK_FEATURES, arm, generate_pool, load_pool, load_scene, save_pool
from asqrl.envs.jaco import to_trajectory_pool
from asqrl.errors import AsqError
from asqrl.reference import ReferenceDistributions
from jaco_reference import END_EFFECTOR_ORIGIN, JOINT_LIMITS, JOINT_ORIGINS, LIMITED, LOWER, UPPER
from jaco_reference import forward_kinematics as reference_fk

JACO = arm()
CHAIN = JACO.chain
FEATURES = JACO.features
forward_kinematics = CHAIN.forward_kinematics


def urdf_path():
    return package_asset("jaco", "j2s7s300.urdf")


def random_q(n, seed=0):
    return np.random.default_rng(seed).uniform(-2 * np.pi, 2 * np.pi, size=(n, 7))


def test_forward_kinematics_matches_pybullet_on_the_shipped_urdf():
    p = pytest.importorskip("pybullet")
    q = random_q(200)
    pos, rot = forward_kinematics(q)
    cid = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=cid)
        assert p.getNumJoints(robot, physicsClientId=cid) == 8
        worst = 0.0
        for n in range(len(q)):
            for j in range(7):
                p.resetJointState(robot, j, q[n, j], physicsClientId=cid)
            for link in range(8):
                state = p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=cid)
                r = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
                worst = max(worst, np.abs(np.array(state[4]) - pos[n, link]).max(), np.abs(r - rot[n, link]).max())
    finally:
        p.disconnect(cid)
    assert worst < 1e-6


def test_shipped_urdf_follows_the_joint_table():
    root = ET.parse(urdf_path()).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    for i, ((xyz, rpy), limits) in enumerate(zip(JOINT_ORIGINS, JOINT_LIMITS), start=1):
        joint = joints[f"joint_{i}"]
        origin = joint.find("origin")
        assert np.allclose([float(v) for v in origin.get("xyz").split()], xyz, atol=1e-12)
        assert np.allclose([float(v) for v in origin.get("rpy").split()], rpy, atol=1e-12)
        assert joint.find("axis").get("xyz") == "0 0 1"
        assert joint.get("type") == ("revolute" if limits else "continuous")
        if limits:
            lim = joint.find("limit")
            assert (float(lim.get("lower")), float(lim.get("upper"))) == limits
    ee = joints["end_effector_joint"].find("origin")
    assert np.allclose([float(v) for v in ee.get("xyz").split()], END_EFFECTOR_ORIGIN[0])


def test_the_urdf_chain_equals_the_hand_written_kinematics():
    q = random_q(2000, seed=4)
    pos, rot = forward_kinematics(q)
    ref_pos, ref_rot = reference_fk(q)
    assert np.abs(pos - ref_pos).max() <= 1e-12 and np.abs(rot - ref_rot).max() <= 1e-12
    assert CHAIN.link_names[-1] == "end_effector" and CHAIN.joint_names == tuple(f"joint_{i}" for i in range(1, 8))


def test_kinematics_are_rigid_and_shaped():
    pos, rot = forward_kinematics(random_q(50).reshape(5, 10, 7))
    assert pos.shape == (5, 10, 8, 3) and rot.shape == (5, 10, 8, 3, 3)
    eye = np.einsum("...ij,...kj->...ik", rot, rot)
    assert np.allclose(eye, np.eye(3)) and np.allclose(np.linalg.det(rot), 1)
    # link lengths do not depend on the joint angles
    dist = np.linalg.norm(np.diff(pos, axis=-2), axis=-1)
    assert np.allclose(dist, dist.reshape(-1, 7)[0])


@pytest.mark.parametrize("bad,message", [
    (np.zeros((4, 6)), r"\(N, 7\)"),
    (np.zeros(3), r"\(N, 7\)"),
    (np.full((2, 7), np.nan), "NaN"),
])
def test_bad_joint_arrays(bad, message):
    with pytest.raises(AsqError, match=message):
        forward_kinematics(bad)


def test_inverse_kinematics_reaches_targets_with_the_cup_upright():
    q0 = np.tile([0.3, 3.0, 0.3, 3.0, 0.3, 3.0, 0.3], (3, 1))  # mid-range for the limited joints
    targets = np.array([[0.3, 0.4, 0.2], [-0.3, 0.5, 0.1], [0.0, 0.7, 0.3]])
    q, err = CHAIN.inverse_kinematics(targets, q0, axis=0, direction=np.array([0.0, 0.0, 1.0]), iterations=150)
    assert np.all(err < 0.01)
    _, rot = forward_kinematics(q)
    assert np.all(rot[:, 7, 2, 0] > 0.99)


def test_deformations_are_smooth_and_keep_the_ends():
    basis = deformation_basis()
    assert basis.shape == (19, 19) and np.allclose(basis.max(axis=0), 1)
    rng = np.random.default_rng(0)
    paths = straight_paths(CHAIN, random_q(3, 1), random_q(3, 2))
    assert paths.shape == (3, N_WAYPOINTS, 7)
    bent = perturb(paths, 4, rng, basis)
    assert np.allclose(bent[:, :, 0], paths[:, None, 0]) and np.allclose(bent[:, :, -1], paths[:, None, -1])
    assert not np.allclose(bent, paths[:, None])
    jerk = np.abs(np.diff(bent, n=3, axis=2)).max()
    assert jerk < 0.5 * np.abs(bent - paths[:, None]).max()


def test_continuous_joints_take_the_short_way():
    start, goal = np.zeros((1, 7)), np.zeros((1, 7))
    goal[0, 0] = 2 * np.pi - 0.1
    assert np.isclose(straight_paths(CHAIN, start, goal)[0, -1, 0], -0.1)


@pytest.fixture(scope="module")
def reduced():
    return generate_pool(pairs=1000, per_pair=10, seed=1)


def test_reduced_pool_shapes_and_constraints(reduced):
    assert reduced.q.shape == (10_000, N_WAYPOINTS, 7) and reduced.features.shape == (10_000, 8)
    assert reduced.feature_names == tuple(f.name for f in FEATURES)
    assert np.bincount(reduced.pair).tolist() == [10] * 1000
    assert set(np.unique(reduced.split)) == {"train", "val", "test"}
    scene = load_scene()
    feats, ee = JACO.trajectory_features(reduced.q)
    assert np.allclose(feats, reduced.features)
    assert ee[..., 2].min() >= 0.0 and scene.over_table(ee[..., :2]).all()
    limited = reduced.q[..., LIMITED]
    assert np.all((limited >= LOWER[LIMITED]) & (limited <= UPPER[LIMITED]))
    # ten distinct perturbations of one straight line: shared ends, different middles
    pair = reduced.q[:10]
    assert np.allclose(pair[:, 0], pair[0, 0]) and np.allclose(pair[:, -1], pair[0, -1])
    assert len({tuple(np.round(t[10], 6)) for t in pair}) == 10


def test_every_feature_varies(reduced):
    spread = reduced.features.std(axis=0) / np.ptp(reduced.features, axis=0)
    assert np.all(spread > 0.05)


def test_generation_is_deterministic():
    a, b = generate_pool(pairs=30, seed=7), generate_pool(pairs=30, seed=7)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.split, b.split)
    assert not np.array_equal(a.q, generate_pool(pairs=30, seed=8).q)


def test_states_have_the_papers_109_numbers_in_order(reduced):
    q = reduced.q[:3]
    s = JACO.states(q)
    assert s.shape == (3, N_WAYPOINTS, STATE_DIM) and STATE_DIM == 109
    pos, rot = forward_kinematics(q)
    assert np.array_equal(s[..., :7], q)
    assert np.allclose(s[..., 7:70].reshape(3, N_WAYPOINTS, 7, 3, 3), rot[..., :7, :, :])
    assert np.allclose(s[..., 70:91].reshape(3, N_WAYPOINTS, 7, 3), pos[..., :7, :])
    assert np.allclose(s[0, 0, 91:94], load_scene().objects["laptop"].position)


def test_save_and_load(reduced, tmp_path):
    path = save_pool(reduced, tmp_path)
    assert path.name == "pool.npz" and path.stat().st_size < 15e6
    back = load_pool(tmp_path)
    assert np.array_equal(back.q, reduced.q) and np.array_equal(back.features, reduced.features)
    assert back.meta["pairs"] == 1000 and back.meta["scene"]["objects"]["laptop"]["position"] == [0.32, 0.55, 0.0]
    (tmp_path / "pool.npz").write_bytes(b"not a zip")
    with pytest.raises(AsqError, match="cannot read pool"):
        load_pool(tmp_path)


@pytest.mark.parametrize("neglected", TASK_FEATURES)
def test_detector_recovers_each_planted_task_feature(reduced, neglected):
    pool = to_trajectory_pool(reduced, 4)
    refs = ReferenceDistributions.build(pool, beta=80.0, n_demos=10)
    human = SimulatedHuman(pool, np.ones(4), neglected=(neglected,), beta=80.0)
    hits = sum(detect(pool.phi_all[human.demonstrate(10, rng=np.random.default_rng(s))], refs).underspecified
               == (neglected,) for s in range(10))
    assert hits >= 8


def test_settings():
    four = get_environment("jaco")
    eight = get_environment("jaco8")
    assert four.names == TASK_FEATURES and len(eight.names) == 8
    assert get_environment("jaco", features=8).names == eight.names
    assert eight.theta_star.tolist() == [1, 1, 1, 1, 0, 0, 0, 0]
    assert (four.beta_ref, four.n_iter, four.lr) == (80.0, 1000, 0.001)
    with pytest.raises(AsqError, match="4 or 8"):
        get_environment("jaco", features=5)
    for f in FEATURES:
        assert f.description[0].islower() and len(f.description.split()) >= 3


def write(path, data):
    path.write_text(json.dumps(data))
    return path


def scene_data():
    return json.loads(package_asset("jaco", "scene.json").read_text())


def test_scene_errors(tmp_path):
    data = scene_data()
    del data["objects"]["fork"]
    with pytest.raises(AsqError, match="missing object 'fork'"):
        load_scene(write(tmp_path / "a.json", data))
    data = scene_data()
    data["features"][0]["kind"] = "closeness"
    with pytest.raises(AsqError, match="feature 'laptop': kind must be one of distance, height, alignment"):
        load_scene(write(tmp_path / "e.json", data))
    data = scene_data()
    data["robot"]["tool"] = "gripper"
    with pytest.raises(AsqError, match="'gripper'"):
        arm(load_scene(write(tmp_path / "f.json", data)))
    data = scene_data()
    data["objects"]["laptop"]["position"] = [0.3, "far"]
    with pytest.raises(AsqError, match="laptop.position"):
        load_scene(write(tmp_path / "b.json", data))
    data = scene_data()
    data["objects"]["bowl"]["size"] = [0.1, -0.1, 0.1]
    with pytest.raises(AsqError, match="bowl.size must be positive"):
        load_scene(write(tmp_path / "c.json", data))
    (tmp_path / "d.json").write_text("{oops")
    with pytest.raises(AsqError, match="cannot read scene file"):
        load_scene(tmp_path / "d.json")
    with pytest.raises(AsqError, match="does not exist"):
        load_scene(tmp_path / "none.json")


def test_scene_in_toml(tmp_path):
    data = scene_data()
    lines = ['safety_radius = 0.4', 'upright = "x"', '[robot]', 'urdf = "package:jaco/j2s7s300.urdf"',
             'tool = "end_effector"', '[endpoints]', f"sample = {data['endpoints']['sample']}",
             '[table]', 'center = [0.0, 0.5]', 'size = [1.6, 1.1]']
    for name, spec in data["objects"].items():
        lines += [f"[objects.{name}]", f"position = {spec['position']}", f"size = {spec['size']}"]
    for f in data["features"]:
        lines += ["[[features]]"] + [f"{k} = {json.dumps(v)}" for k, v in f.items()]
    (tmp_path / "s.toml").write_text("\n".join(lines) + "\n")
    scene = load_scene(tmp_path / "s.toml")
    assert scene.safety_radius == 0.4 and scene.objects["human"].position[0] == -0.85
    assert [f["name"] for f in scene.features] == [f.name for f in FEATURES] and scene.features[0]["cap"] == 0.4
