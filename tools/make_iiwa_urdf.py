"""Write examples/iiwa/iiwa14.urdf, a KUKA LBR iiwa 14 R820, from its published kinematics.

Run once after changing a number (`.venv/bin/python tools/make_iiwa_urdf.py [OUTPUT]`); the URDF is
committed, and the output is the same bytes on every run.

Kinematics: KUKA's "LBR iiwa 7 R800, LBR iiwa 14 R820 Specification" gives the iiwa 14 R820's
lengths along the stretched arm: 0.36 m from the base's mounting face to the A2 axis, 0.42 m from
A2 to A4, 0.40 m from A4 to A6 and 0.126 m from A6 to the flange. Axes A2, A4 and A6 cross the arm's
line (A1, A3, A5, A7 all lie on it at q = 0, pointing straight up), so the arm is a modified (Craig)
Denavit–Hartenberg table with every a = 0 and α = ±π/2 (written like tools/make_fr3_urdf.py: a step
Rx(α)·Tx(a)·Rz(θ)·Tz(d) is a joint origin xyz = (a, −d·sin α, d·cos α), rpy = (α, 0, 0)). The signs
of α give the positive directions at q = 0: A1, A3, A5, A7 about world +z, A2 and A6 about +y, A4
about −y, as in PyBullet's kuka_iiwa/model.urdf (the test compares the two). Frame 7 sits at the
flange (d7 = 0.126 m), so ``iiwa_link_7`` is the flange frame, aligned with the base at q = 0.

Limits: the specification's axis ranges, ±170°, ±120°, ±170°, ±120°, ±170°, ±120°, ±175°, and the
iiwa 14 R820's maximal speeds, 85, 85, 100, 75, 130, 135, 135 °/s (both written here in radians).
Efforts: the maximal torques 320, 320, 176, 176, 110, 40, 40 N·m (nothing in asqrl reads them).

What could be checked here (no KUKA document is on this machine, so none of the numbers was read
in KUKA's own text): PyBullet's kuka_iiwa/model.urdf (an iiwa 14 model from rtkg/lbr_iiwa) has the
ranges to the digit (2.96705972839 = 170° …), the lengths 0.1575 + 0.2025 = 0.36, 0.2045 + 0.2155 =
0.42, 0.1845 + 0.2155 = 0.40 m and the joint directions above. Its last frame, ``lbr_iiwa_link_7``,
is 0.081 m past A6 and it has no flange frame, so the 0.126 m is not confirmed by it (a third-party
MATLAB model in the public code index has 0.36, 0.42, 0.40, 0.126 m). Its velocity limits are a
placeholder 10 rad/s. The speeds and torques match the table that Drake's iiwa_description README
quotes from KUKA's "LBR iiwa" brochure (p. 30) for the iiwa 14. (That MATLAB model gives 98, 98,
100, 130, 140, 180, 180 °/s for the iiwa 14 and the ones used here for the iiwa 7, the reverse of
Drake's README; the iiwa 7 R800 being, as far as known here, the faster arm, Drake's is kept.)

Beyond the flange: a plain gripper ``iiwa_gripper`` drawn 0.15 m long along the flange's z, and a
``cup`` frame at its end turned by π about x, so that the cup's up axis (its z) points world-up
when the flange points straight down, as in the FR3's URDF. Links are drawn with cylinders.
"""
import argparse
from pathlib import Path

import numpy as np
from urdf_parts import f, origin, segment  # tools/urdf_parts.py

D = (0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126)  # d_i: base→A2, A2→A4, A4→A6, A6→flange (the a_i are all 0)
ALPHA = (0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, np.pi / 2)
GRIPPER = 0.15
RANGE_DEG = (170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0)
VELOCITY_DEG = (85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0)
EFFORT = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)
OUTPUT = Path(__file__).parents[1] / "examples/iiwa/iiwa14.urdf"


def urdf() -> str:
    inertial = ('    <inertial><origin xyz="0 0 0"/><mass value="1"/>'
                '<inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>')
    joint = '    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="orange"/></visual>'
    origins = [origin(0.0, d, al) for d, al in zip(D, ALPHA)]  # every a_i is 0
    nexts = [o[0] for o in origins]
    out = ['<?xml version="1.0"?>',
           '<!-- KUKA LBR iiwa 14 R820: lengths, axis ranges and speeds as published by KUKA;',
           '     written by asqrl (tools/make_iiwa_urdf.py), drawn with primitive shapes. -->',
           '<robot name="iiwa14">',
           '  <material name="white"><color rgba="0.93 0.93 0.93 1"/></material>',
           '  <material name="orange"><color rgba="1.0 0.42 0.04 1"/></material>',
           '  <material name="grey"><color rgba="0.35 0.35 0.38 1"/></material>',
           '  <material name="cup"><color rgba="0.85 0.3 0.25 1"/></material>']
    for i in range(8):
        out += [f'  <link name="iiwa_link_{i}">', inertial]
        if 0 < i < 7:
            out.append(joint)
        if i < 7:
            seg = segment(nexts[i], radius=0.06)
            if seg:
                out.append(seg)
        else:
            out.append('    <visual><origin xyz="0 0 -0.01"/><geometry><cylinder radius="0.05" length="0.02"/>'
                       '</geometry><material name="grey"/></visual>')  # the flange
        out.append('  </link>')
    for i, (xyz, rpy) in enumerate(origins, start=1):
        limit, speed = np.radians(RANGE_DEG[i - 1]), np.radians(VELOCITY_DEG[i - 1])
        out += [f'  <joint name="iiwa_joint_{i}" type="revolute">',
                f'    <parent link="iiwa_link_{i - 1}"/><child link="iiwa_link_{i}"/>',
                f'    <origin xyz="{f(xyz)}" rpy="{f(rpy)}"/><axis xyz="0 0 1"/>',
                f'    <limit lower="{f([-limit])}" upper="{f([limit])}" effort="{EFFORT[i - 1]}" '
                f'velocity="{f([speed])}"/>',
                '  </joint>']
    out += ['  <link name="iiwa_gripper">', inertial,
            segment((0.0, 0.0, GRIPPER), radius=0.035, material="grey"),
            '  </link>',
            '  <joint name="iiwa_gripper_joint" type="fixed">',
            '    <parent link="iiwa_link_7"/><child link="iiwa_gripper"/>',
            '    <origin xyz="0 0 0" rpy="0 0 0"/>',
            '  </joint>',
            '  <link name="cup">', inertial,
            '    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.04" length="0.1"/></geometry>'
            '<material name="cup"/></visual>',
            '  </link>',
            '  <joint name="cup_joint" type="fixed">',
            '    <parent link="iiwa_gripper"/><child link="cup"/>',
            f'    <origin xyz="0 0 {GRIPPER}" rpy="{f([np.pi, 0.0, 0.0])}"/>',
            '  </joint>',
            '</robot>']
    return "\n".join(out) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("output", nargs="?", type=Path, default=OUTPUT, help=f"where to write (default {OUTPUT})")
    path = parser.parse_args().output
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf(), encoding="utf-8")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
