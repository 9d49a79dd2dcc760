"""Write src/asqrl/envs/jaco/assets/j2s7s300.urdf from Kinova's joint table.

The table lives with the hand-written reference kinematics in tests/envs/jaco_reference.py,
against which the tests hold the URDF chain. Run once after changing the table
(`.venv/bin/python tools/make_jaco_urdf.py`); the URDF is shipped.
Links are drawn as cylinders from each joint to the next, with a sphere at each joint;
the end effector carries a gripper block and the cup (its up axis along the end effector x axis).
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1] / "tests" / "envs"))
from jaco_reference import END_EFFECTOR_ORIGIN, JOINT_LIMITS, JOINT_ORIGINS  # noqa: E402

def seg_rpy(v):
    # rpy that turns the z axis onto v
    v = np.asarray(v, float); n = np.linalg.norm(v)
    if n < 1e-9: return (0.0, 0.0, 0.0), 0.0
    d = v / n
    pitch = np.arctan2(np.hypot(d[0], d[1]), d[2]); yaw = np.arctan2(d[1], d[0])
    return (0.0, pitch, yaw), n

def f(x): return " ".join(repr(float(v)) for v in x)
colors = {"carbon": "0.15 0.15 0.17 1", "ring": "0.55 0.55 0.6 1", "cup": "0.92 0.92 0.88 1", "coffee": "0.35 0.2 0.1 1"}
out = ['<?xml version="1.0"?>',
       '<!-- Kinova Jaco 2, 7 DoF, spherical wrist (j2s7s300), drawn with primitive shapes.',
       '     Joint origins follow Kinova\'s published description; written by asqrl. -->',
       '<robot name="j2s7s300">']
for name, rgba in colors.items():
    out.append(f'  <material name="{name}"><color rgba="{rgba}"/></material>')
def inertial():
    return '    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>'
# base
out += ['  <link name="base_link">', inertial(),
        '    <visual><origin xyz="0 0 0.075"/><geometry><cylinder radius="0.045" length="0.15"/></geometry><material name="carbon"/></visual>',
        '  </link>']
links = [f"link_{i}" for i in range(1, 8)]
children = [o[0] for o in JOINT_ORIGINS[1:]] + [END_EFFECTOR_ORIGIN[0]]
for i, link in enumerate(links):
    out.append(f'  <link name="{link}">'); out.append(inertial())
    rpy, length = seg_rpy(children[i])
    mid = np.asarray(children[i]) / 2
    radius = 0.04 if i < 4 else 0.032
    out.append(f'    <visual><origin xyz="{f(mid)}" rpy="{f(rpy)}"/><geometry><cylinder radius="{radius}" length="{length:.6g}"/></geometry><material name="carbon"/></visual>')
    out.append(f'    <visual><origin xyz="0 0 0"/><geometry><sphere radius="{radius * 1.15:.4g}"/></geometry><material name="ring"/></visual>')
    out.append('  </link>')
parents = ["base_link"] + links[:-1]
for i, ((xyz, rpy), lim) in enumerate(zip(JOINT_ORIGINS, JOINT_LIMITS)):
    kind = "revolute" if lim else "continuous"
    out.append(f'  <joint name="joint_{i + 1}" type="{kind}">')
    out.append(f'    <parent link="{parents[i]}"/><child link="{links[i]}"/>')
    out.append(f'    <origin xyz="{f(xyz)}" rpy="{f(rpy)}"/><axis xyz="0 0 1"/>')
    if lim:
        out.append(f'    <limit lower="{lim[0]}" upper="{lim[1]}" effort="40" velocity="1"/>')
    else:
        out.append('    <limit effort="40" velocity="1"/>')
    out.append('  </joint>')
# end effector with a gripper block and the cup (its up axis is the EE x axis)
out += ['  <link name="end_effector">', inertial(),
        '    <visual><origin xyz="0 0 -0.05"/><geometry><box size="0.07 0.09 0.08"/></geometry><material name="ring"/></visual>',
        '    <visual><origin xyz="0 0 0.0" rpy="0 1.5707963 0"/><geometry><cylinder radius="0.04" length="0.1"/></geometry><material name="cup"/></visual>',
        '    <visual><origin xyz="0.045 0 0.0" rpy="0 1.5707963 0"/><geometry><cylinder radius="0.036" length="0.012"/></geometry><material name="coffee"/></visual>',
        '  </link>',
        '  <joint name="end_effector_joint" type="fixed">',
        '    <parent link="link_7"/><child link="end_effector"/>',
        f'    <origin xyz="{f(END_EFFECTOR_ORIGIN[0])}" rpy="{f(END_EFFECTOR_ORIGIN[1])}"/>',
        '  </joint>', '</robot>']
open(Path(__file__).parents[1] / "src/asqrl/envs/jaco/assets/j2s7s300.urdf", "w").write("\n".join(out) + "\n")
