"""Write src/asqrl/envs/franka/assets/fr3.urdf from Franka's published kinematics of the FR3.

Run once after changing a number (`.venv/bin/python tools/make_fr3_urdf.py`); the URDF is shipped.

Kinematics: the modified (Craig) Denavit–Hartenberg table that Franka publishes for
its arms (the FR3 shares the Panda's): joint i has a_{i-1}, d_i, α_{i-1}, and the
flange sits d = 0.107 m along the last z axis. A modified-DH step
Rx(α)·Tx(a)·Rz(θ)·Tz(d) is, in URDF terms, a joint origin with
xyz = (a, −d·sin α, d·cos α) and rpy = (α, 0, 0), turning about its local z.

Limits: Franka's documentation, "Robot and interface specifications", section
"Limits for Franka Research 3" (frankaemika.github.io/docs/control_parameters.html),
q_min / q_max and the maximal joint velocities.

Beyond the flange: the hand (rotated −π/4 about z, as Franka mounts it), the TCP
0.1034 m further along z (Franka's default TCP offset), and a ``cup`` frame at the
TCP turned by π about x, so that the mug's up axis is the cup frame's z when the
gripper points down. Links are drawn with cylinders; `asq render` swaps in the
Panda meshes of PyBullet's data package when it is installed.
"""
from pathlib import Path

import numpy as np
from urdf_parts import f, origin, segment  # tools/urdf_parts.py

A = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088)
D = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0)
ALPHA = (0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2)
FLANGE = 0.107
TCP = 0.1034
Q_MIN = (-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159)
Q_MAX = (2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159)
VELOCITY = (2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26)
EFFORT = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


def main() -> None:
    inertial = ('    <inertial><origin xyz="0 0 0"/><mass value="1"/>'
                '<inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>')
    joint = '    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="grey"/></visual>'
    origins = [origin(a, d, al) for a, d, al in zip(A, D, ALPHA)]
    nexts = [o[0] for o in origins] + [(0.0, 0.0, FLANGE)]
    out = ['<?xml version="1.0"?>',
           '<!-- Franka Research 3 (FR3): modified DH parameters and joint limits as published by Franka;',
           '     written by asqrl (tools/make_fr3_urdf.py), drawn with primitive shapes. -->',
           '<robot name="fr3">',
           '  <material name="white"><color rgba="0.93 0.93 0.93 1"/></material>',
           '  <material name="grey"><color rgba="0.35 0.35 0.38 1"/></material>',
           '  <material name="cup"><color rgba="0.85 0.3 0.25 1"/></material>']
    for i in range(9):
        out.append(f'  <link name="fr3_link{i}">')
        out.append(inertial)
        if i == 0:
            out.append('    <visual><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.07" length="0.2"/></geometry>'
                       '<material name="white"/></visual>')
        elif i <= 7:
            out.append(joint)
            seg = segment(nexts[i])
            if seg:
                out.append(seg)
        out.append('  </link>')
    for i, ((xyz, rpy), lo, hi, vel, eff) in enumerate(zip(origins, Q_MIN, Q_MAX, VELOCITY, EFFORT), start=1):
        out += [f'  <joint name="fr3_joint{i}" type="revolute">',
                f'    <parent link="fr3_link{i - 1}"/><child link="fr3_link{i}"/>',
                f'    <origin xyz="{f(xyz)}" rpy="{f(rpy)}"/><axis xyz="0 0 1"/>',
                f'    <limit lower="{lo}" upper="{hi}" effort="{eff}" velocity="{vel}"/>',
                '  </joint>']
    out += ['  <joint name="fr3_joint8" type="fixed">',
            '    <parent link="fr3_link7"/><child link="fr3_link8"/>',
            f'    <origin xyz="0 0 {FLANGE}" rpy="0 0 0"/>',
            '  </joint>',
            '  <link name="fr3_hand">', inertial,
            '    <visual><origin xyz="0 0 0.03"/><geometry><box size="0.06 0.2 0.06"/></geometry>'
            '<material name="white"/></visual>',
            '  </link>',
            '  <joint name="fr3_hand_joint" type="fixed">',
            '    <parent link="fr3_link8"/><child link="fr3_hand"/>',
            f'    <origin xyz="0 0 0" rpy="0 0 {f([-np.pi / 4])}"/>',
            '  </joint>',
            '  <link name="fr3_hand_tcp">', inertial, '  </link>',
            '  <joint name="fr3_hand_tcp_joint" type="fixed">',
            '    <parent link="fr3_hand"/><child link="fr3_hand_tcp"/>',
            f'    <origin xyz="0 0 {TCP}" rpy="0 0 0"/>',
            '  </joint>',
            '  <link name="cup">', inertial,
            '    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.04" length="0.1"/></geometry>'
            '<material name="cup"/></visual>',
            '  </link>',
            '  <joint name="cup_joint" type="fixed">',
            '    <parent link="fr3_hand_tcp"/><child link="cup"/>',
            f'    <origin xyz="0 0 0" rpy="{f([np.pi, 0.0, 0.0])}"/>',
            '  </joint>',
            '</robot>']
    path = Path(__file__).parents[1] / "src/asqrl/envs/franka/assets/fr3.urdf"
    path.write_text("\n".join(out) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
