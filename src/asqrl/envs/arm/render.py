"""Pictures of an arm scene: the PyBullet scene with the arm along a trajectory, and a
top-down plot of tool paths over the object layout.

The 3-D picture uses PyBullet's headless TinyRenderer (no screen, no GPU). The arm
is drawn at the start, middle and end of the trajectory (lighter = earlier) and
the tool's path as a string of beads from blue (start) to red (end). Where the
scene's URDF is the shipped FR3 and PyBullet's data package is installed, the arm
is drawn with the Panda's meshes from that package (the FR3 looks the same),
else with the URDF's own shapes.
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import numpy as np

from ...errors import AsqError
from ...files import atomic_path


def _pybullet():
    try:
        import pybullet
    except ImportError:
        raise AsqError("rendering needs PyBullet: pip install 'asqrl[jaco]'") from None
    return pybullet


def _box(p, cid, center, half, rgba):
    shape = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba), physicsClientId=cid)
    return p.createMultiBody(baseVisualShapeIndex=shape, basePosition=list(center), physicsClientId=cid)


def _sphere(p, cid, center, radius, rgba):
    shape = p.createVisualShape(p.GEOM_SPHERE, radius=radius, rgbaColor=list(rgba), physicsClientId=cid)
    return p.createMultiBody(baseVisualShapeIndex=shape, basePosition=list(center), physicsClientId=cid)


def _cylinder(p, cid, center, radius, length, rgba):
    shape = p.createVisualShape(p.GEOM_CYLINDER, radius=radius, length=length, rgbaColor=list(rgba),
                                physicsClientId=cid)
    return p.createMultiBody(baseVisualShapeIndex=shape, basePosition=list(center), physicsClientId=cid)


def build_scene(p, cid: int, scene) -> None:
    """Table, floor and the objects as visual-only bodies, each drawn by its shape."""
    cx, cy = scene.table_center
    sx, sy = scene.table_size
    t = scene.table_thickness
    top = scene.table_top
    floor = top - scene.table_height_above_floor
    _box(p, cid, (cx, cy, floor - 0.01), (3, 3, 0.01), (0.82, 0.8, 0.76, 1))
    _box(p, cid, (cx, cy, top - t / 2), (sx / 2, sy / 2, t / 2), (0.62, 0.45, 0.3, 1))
    for dx in (-1, 1):
        for dy in (-1, 1):
            leg = (cx + dx * (sx / 2 - 0.05), cy + dy * (sy / 2 - 0.05), (floor + top - t) / 2)
            _box(p, cid, leg, (0.025, 0.025, (top - t - floor) / 2), (0.45, 0.32, 0.2, 1))
    if abs(top) > 1e-3:  # the base stands on a plinth (or in a recess): draw the plinth
        low, high = min(top, 0.0), max(top, 0.0)
        _box(p, cid, (0.0, 0.0, (low + high) / 2), (0.09, 0.09, (high - low) / 2), (0.35, 0.35, 0.38, 1))
    for name, o in scene.objects.items():
        rgba = (*o.color, 1)
        x, y, z = o.position
        w, d, h = o.size
        if o.shape == "person":  # facing the table: the shoulders run across the line to its centre
            trousers, shirt = (0.2, 0.25, 0.4, 1), (0.3, 0.55, 0.35, 1)
            faces_x = abs(cx - x) >= abs(cy - y)

            def at(across: float) -> tuple[float, float]:
                return (x, y + across) if faces_x else (x + across, y)

            def half(depth: float, width: float) -> tuple[float, float]:
                return (depth, width) if faces_x else (width, depth)

            for side in (-1, 1):
                _box(p, cid, (*at(side * d / 4), z + 0.25 * h), (*half(w / 4, d / 5), 0.25 * h), trousers)
            _box(p, cid, (x, y, z + 0.66 * h), (*half(w / 3, d / 2), 0.16 * h), shirt)
            for side in (-1, 1):
                _box(p, cid, (*at(side * (d / 2 + 0.04)), z + 0.64 * h), (0.04, 0.04, 0.15 * h), shirt)
            _sphere(p, cid, (x, y, z + 0.9 * h), 0.1, rgba)
        elif o.shape == "laptop":
            _box(p, cid, (x, y, z + h / 2), (w / 2, d / 2, h / 2), rgba)
            _box(p, cid, (x, y + d / 2, z + h + 0.1), (w / 2, 0.01, 0.1), (0.1, 0.12, 0.16, 1))
        elif o.shape == "sphere":
            _sphere(p, cid, (x, y, z + h / 2), h / 2, rgba)
        elif o.shape == "cylinder":
            _cylinder(p, cid, (x, y, z + h / 2), w / 2, h, rgba)
        else:
            _box(p, cid, (x, y, z + h / 2), (w / 2, d / 2, h / 2), rgba)
    targets = getattr(scene.endpoints, "targets", {}) or {}
    for name, xyz in targets.items():  # the study's targets as small flat markers on the table
        _cylinder(p, cid, (xyz[0], xyz[1], 0.002), 0.03, 0.004, (0.95, 0.75, 0.1, 1))


def _drawable_urdf(urdf: Path, folder: Path) -> Path:
    """The URDF to draw: the shipped FR3 with the Panda's meshes from pybullet_data if installed, else as is."""
    if urdf.name != "fr3.urdf":
        return urdf
    try:
        import pybullet_data
    except ImportError:
        return urdf
    meshes = Path(pybullet_data.getDataPath()) / "franka_panda" / "meshes" / "visual"
    if not meshes.is_dir():
        return urdf
    text = urdf.read_text(encoding="utf-8")

    def with_mesh(match: re.Match) -> str:
        index, body = match.group(1), match.group(2)
        mesh = meshes / f"link{index}.obj"
        if not mesh.is_file():
            return match.group(0)
        body = re.sub(r"<visual>.*?</visual>|<visual><origin[^>]*/><geometry>.*?</visual>", "", body, flags=re.S)
        visual = (f'<visual><origin xyz="0 0 0"/><geometry><mesh filename="{mesh}"/></geometry>'
                  '<material name="white"/></visual>')
        return f'<link name="fr3_link{index}">{body}{visual}</link>'

    text = re.sub(r'<link name="fr3_link(\d)">(.*?)</link>', with_mesh, text, flags=re.S)
    out = folder / "fr3_meshes.urdf"
    out.write_text(text, encoding="utf-8")
    return out


def render_trajectory(
    arm,
    q: np.ndarray,
    path: str | os.PathLike[str],
    size: tuple[int, int] = (1024, 768),
    camera: tuple[float, float, float] = (2.3, 35.0, -24.0),
    target: tuple[float, float, float] | None = None,
) -> None:
    """Render the scene with the arm along one (T, dof) trajectory to a PNG.

    ``camera`` is (distance, yaw, pitch) in PyBullet's convention, looking at ``target``
    (default: above the table's centre).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = _pybullet()
    q = arm.chain.check(np.asarray(q, dtype=float))
    scene = arm.scene
    look = target if target is not None else (float(scene.table_center[0]) - 0.1, float(scene.table_center[1]) - 0.05,
                                              0.15)
    cid = p.connect(p.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as scratch:
            urdf = _drawable_urdf(scene.urdf, Path(scratch))
            build_scene(p, cid, scene)
            poses = [0, len(q) // 2, len(q) - 1]
            for k, t in enumerate(poses):
                robot = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=cid)
                index = {p.getJointInfo(robot, i, physicsClientId=cid)[1].decode(): i
                         for i in range(p.getNumJoints(robot, physicsClientId=cid))}
                for name, value in zip(arm.chain.joint_names, q[t]):
                    p.resetJointState(robot, index[name], float(value), physicsClientId=cid)
                if k < len(poses) - 1:  # lighter ghosts for the earlier poses
                    shade = 0.55 + 0.15 * k
                    for link in range(p.getNumJoints(robot, physicsClientId=cid)):  # not the shared base
                        p.changeVisualShape(robot, link, rgbaColor=[shade, shade, shade + 0.05, 1],
                                            physicsClientId=cid)
        tool = arm.chain.forward_kinematics(q)[0][:, -1]
        for t, xyz in enumerate(tool):
            w = t / max(1, len(tool) - 1)
            _sphere(p, cid, xyz, 0.012, (w, 0.2, 1 - w, 1))
        width, height = size
        view = p.computeViewMatrixFromYawPitchRoll(cameraTargetPosition=list(look), distance=camera[0],
                                                   yaw=camera[1], pitch=camera[2], roll=0, upAxisIndex=2,
                                                   physicsClientId=cid)
        proj = p.computeProjectionMatrixFOV(fov=45, aspect=width / height, nearVal=0.05, farVal=10,
                                            physicsClientId=cid)
        _, _, rgba, _, _ = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER,
                                            lightDirection=[1, -1, 2], shadow=0, physicsClientId=cid)
    finally:
        p.disconnect(cid)
    image = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]
    with atomic_path(path) as tmp:
        plt.imsave(tmp, image, format="png")


def plot_paths(arm, q: np.ndarray, path: str | os.PathLike[str], labels: list[str] | None = None,
               title: str = "", groups: list[str] | None = None) -> None:
    """Top-down view: tool paths of (M, T, dof) trajectories over the table, the objects and the targets.

    With ``groups`` (one name per path) paths are coloured by group and the legend
    names groups; otherwise each path has its own colour.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = arm.scene
    tool = arm.chain.forward_kinematics(np.asarray(q, dtype=float))[0][..., -1, :]
    fig, ax = plt.subplots(figsize=(7.5, 6.0))
    cx, cy = scene.table_center
    sx, sy = scene.table_size
    _draw_table(ax, scene, table_color="#d9c3a5", fontsize=10, small=9, target_size=8, name_targets=True)
    if groups:
        palette = dict(zip(dict.fromkeys(groups), ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]))
        colors = [palette[g] for g in groups]
        legend = [g if g not in groups[:i] else None for i, g in enumerate(groups)]
    else:
        colors = plt.cm.viridis(np.linspace(0, 0.9, len(tool)))
        legend = labels or [None] * len(tool)
    for xyz, c, name in zip(tool, colors, legend):
        ax.plot(xyz[:, 0], xyz[:, 1], color=c, lw=1.6, zorder=3, label=name)
        ax.plot(*xyz[0, :2], "o", color=c, ms=5, zorder=4)
        ax.plot(*xyz[-1, :2], "s", color=c, ms=5, zorder=4)
    ax.set_aspect("equal")
    xs = [cx - sx / 2, cx + sx / 2] + [o.position[0] for o in scene.objects.values()]
    ys = [cy - sy / 2, cy + sy / 2] + [o.position[1] for o in scene.objects.values()]
    ax.set_xlim(min(xs) - 0.3, max(xs) + 0.3)
    ax.set_ylim(min(ys) - 0.2, max(ys) + 0.2)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or "tool paths, top view (○ start, □ goal)")
    if groups or labels:
        ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=130, format="png")
    plt.close(fig)


def _coloured_path(ax, xyz: np.ndarray, values: np.ndarray, norm, cmap, style: str, width: float, three_d: bool):
    """A path whose segments take the colour of the feature's value (mean of their two waypoints)."""
    from matplotlib.collections import LineCollection

    colours = cmap(norm((values[:-1] + values[1:]) / 2))
    if three_d:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        segments = np.stack([xyz[:-1], xyz[1:]], axis=1)
        ax.add_collection3d(Line3DCollection(segments, colors=colours, linewidths=width, linestyles=style))
        ax.scatter(*xyz.T, c=values, cmap=cmap, norm=norm, s=10, depthshade=False)
    else:
        segments = np.stack([xyz[:-1, :2], xyz[1:, :2]], axis=1)
        ax.add_collection(LineCollection(segments, colors=colours, linewidths=width, linestyles=style, zorder=5))
        ax.scatter(xyz[:, 0], xyz[:, 1], c=values, cmap=cmap, norm=norm, s=10, zorder=6)
    ends = (xyz[0], xyz[-1]) if three_d else (xyz[0, :2], xyz[-1, :2])
    ax.plot(*[[v] for v in ends[0]], "o", color="k", mfc="none", ms=7, zorder=7)
    ax.plot(*[[v] for v in ends[1]], "s", color="k", mfc="none", ms=7, zorder=7)


def _draw_table(ax, scene, table_color: str, fontsize: float, small: float, target_size: float,
                name_targets: bool) -> None:
    """From above: the table, the robot at the origin, the objects (named, ``fontsize``) and the targets (marked;
    named too with ``name_targets``); the robot's and the targets' names in ``small``."""
    import matplotlib.pyplot as plt

    cx, cy = scene.table_center
    sx, sy = scene.table_size
    ax.add_patch(plt.Rectangle((cx - sx / 2, cy - sy / 2), sx, sy, color=table_color, zorder=0))
    ax.add_patch(plt.Circle((0, 0), 0.05, color="0.2", zorder=3))
    ax.annotate("robot", (0, 0), xytext=(0.06, -0.06), fontsize=small)
    for name, o in scene.objects.items():
        w, d = o.size[:2]
        x, y = o.position[:2]
        ax.add_patch(plt.Rectangle((x - w / 2, y - d / 2), w, d, color=o.color, zorder=2))
        ax.annotate(name, (x, y), xytext=(x + w / 2 + 0.02, y), fontsize=fontsize, va="center", zorder=4)
    for name, xyz in (scene.endpoints.targets or {}).items():
        ax.plot(xyz[0], xyz[1], marker="x", color="#b8860b", ms=target_size, zorder=4)
        if name_targets:
            ax.annotate(name, (xyz[0], xyz[1]), xytext=(xyz[0] + 0.015, xyz[1] + 0.015), fontsize=small,
                        color="#8b6508")


def _table_view(ax, scene, region) -> None:
    """Top view: the table, the robot, the objects, the targets and the region."""
    import matplotlib.pyplot as plt

    cx, cy = scene.table_center
    sx, sy = scene.table_size
    _draw_table(ax, scene, table_color="#e8dac5", fontsize=8, small=8, target_size=6, name_targets=False)
    if region is not None and region.kind == "distance":
        centre, radius = region.params["centre"], region.params["radius"]
        if radius is not None:
            ax.add_patch(plt.Circle(centre[:2], radius, facecolor="#f4a582", alpha=0.35, edgecolor="#b2182b",
                                    ls="--", zorder=1, label=f"region: within {radius:g} m of the "
                                                             f"{region.params['object']}"))
    xs = [cx - sx / 2, cx + sx / 2] + [o.position[0] for o in scene.objects.values()]
    ys = [cy - sy / 2, cy + sy / 2] + [o.position[1] for o in scene.objects.values()]
    ax.set_xlim(min(xs) - 0.15, max(xs) + 0.15)
    ax.set_ylim(min(ys) - 0.15, max(ys) + 0.15)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _region_3d(ax, scene, region, zmax: float) -> str:
    """The region in the 3-D view; returns its words for the legend."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    top = scene.table_top
    if region.kind == "distance" and region.params["radius"] is not None:
        (x, y, z), r = region.params["centre"], region.params["radius"]
        a = np.linspace(0, 2 * np.pi, 60)
        if region.params["plane"] == "xy":  # a vertical cylinder: the cap does not depend on height
            for h in np.linspace(top, zmax, 3):
                ax.plot(x + r * np.cos(a), y + r * np.sin(a), np.full_like(a, h), color="#b2182b", lw=0.8, ls="--")
            return f"within {r:g} m (in the table's plane) of the {region.params['object']}"
        for tilt in np.linspace(0, np.pi, 4, endpoint=False):  # a sphere, as a few great circles
            ax.plot(x + r * np.cos(a) * np.cos(tilt), y + r * np.cos(a) * np.sin(tilt), z + r * np.sin(a),
                    color="#b2182b", lw=0.8, ls="--")
        return f"within {r:g} m of the {region.params['object']}"
    if region.kind == "height":
        cx, cy = scene.table_center
        sx, sy = scene.table_size
        h = top + region.params["band"]
        box = [[cx - sx / 2, cy - sy / 2], [cx + sx / 2, cy - sy / 2], [cx + sx / 2, cy + sy / 2],
               [cx - sx / 2, cy + sy / 2]]
        ax.add_collection3d(Poly3DCollection([[(u, v, h) for u, v in box]], facecolor="#f4a582", alpha=0.25,
                                             edgecolor="#b2182b"))
        return f"the band up to {region.params['band']:.2f} m above the table ({region.params['prefer']} is better)"
    if region.kind == "tilt":
        return f"the cup's axis within {region.params['degrees']:g}° of upright (arrows: its axis)"
    return region.kind


def plot_explanation(explainer, pool, explanation, path: str | os.PathLike[str]) -> None:
    """Top view and 3-D view of an explanation: the counterfactual pair and the current best path, the feature
    colour-coded along each, the region where it matters; saves a PNG."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    scene = explainer.arm.scene
    feature, pair = explanation.feature, explanation.counterfactual
    description = explanation.description or feature
    column = pool.names.index(feature)
    rows = [pair.matters, pair.ignored, explanation.best]
    names = [f"if {description} mattered (trajectory {pair.matters}, {pool.phi_all[pair.matters, column]:.2f})",
             f"if it did not (trajectory {pair.ignored}, {pool.phi_all[pair.ignored, column]:.2f})",
             f"current best (trajectory {explanation.best}, {pool.phi_all[explanation.best, column]:.2f})"]
    styles, widths = ["solid", (0, (4, 2)), (0, (1, 1.5))], [3.0, 2.4, 1.6]
    xyz = explainer.path(pool, rows)
    values = explainer.waypoint_values(pool, rows, feature)
    norm = plt.Normalize(values.min(), values.max())
    cmap = plt.get_cmap("viridis")
    region = explanation.region
    fig = plt.figure(figsize=(13.0, 6.4))
    top = fig.add_axes([0.06, 0.16, 0.38, 0.64])
    view = fig.add_axes([0.42, 0.08, 0.50, 0.74], projection="3d")
    _table_view(top, scene, region)
    for p, v, s, w, tag in zip(xyz, values, styles, widths, ("mattered", "did not", "now")):
        _coloured_path(top, p, v, norm, cmap, s, w, three_d=False)
        mid = p[len(p) // 2]
        top.annotate(tag, mid[:2], xytext=(6, 6), textcoords="offset points", fontsize=8, zorder=8,
                     bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.5", "alpha": 0.85})
    top.set_title("from above (○ start, □ goal)", fontsize=10)
    cx, cy = scene.table_center
    sx, sy = scene.table_size
    zmax = max(float(xyz[..., 2].max()), scene.table_top + 0.3)
    table = [[cx - sx / 2, cy - sy / 2], [cx + sx / 2, cy - sy / 2], [cx + sx / 2, cy + sy / 2],
             [cx - sx / 2, cy + sy / 2], [cx - sx / 2, cy - sy / 2]]
    view.plot(*np.array(table).T, np.full(5, scene.table_top), color="#8c6d46", lw=1)
    for name, o in scene.objects.items():
        x, y, z = o.position
        h = min(o.size[2], zmax - scene.table_top)
        view.plot([x, x], [y, y], [max(z, scene.table_top), z + o.size[2] if z >= scene.table_top else
                                   scene.table_top + h], color=o.color, lw=4)
        view.text(x, y, max(z, scene.table_top) + 0.02, name, fontsize=7)
    words = _region_3d(view, scene, region, zmax) if region is not None else "none"
    for p, v, s, w in zip(xyz, values, styles, widths):
        _coloured_path(view, p, v, norm, cmap, s, w, three_d=True)
    if region is not None and region.kind == "tilt" and hasattr(explainer, "axis_path"):
        axes = explainer.axis_path(pool, rows[:2], feature)
        for p, a in zip(xyz[:2], axes):
            view.quiver(*p[::2].T, *a[::2].T, length=0.06, color="0.3", lw=0.7)
    view.set_xlabel("x (m)", fontsize=8)
    view.set_ylabel("y (m)", fontsize=8)
    view.set_zlabel("z (m)", fontsize=8)
    view.tick_params(labelsize=7)
    view.set_zlim(scene.table_top, zmax)
    spans = [np.ptp(view.get_xlim()), np.ptp(view.get_ylim()), zmax - scene.table_top]
    spans[2] = max(spans[2], 0.35 * max(spans[:2]))  # heights stretched where the scene is flat, to be seen
    view.set_box_aspect(spans)
    fig.text(0.67, 0.805, "in 3D", ha="center", fontsize=10)
    handles = [Line2D([], [], color="k", ls=s, lw=w) for s, w in zip(styles, widths)]
    handles.append(plt.Rectangle((0, 0), 1, 1, facecolor="#f4a582", alpha=0.5, edgecolor="#b2182b", ls="--"))
    fig.legend(handles, names + [f"region: {words}"], loc="lower center", ncol=2, fontsize=8.5, frameon=False)
    bar = fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), cax=fig.add_axes([0.93, 0.2, 0.012, 0.55]))
    unit = {"distance": "m", "tilt": "cosine of the tilt from upright, 1 = upright"}
    if region is not None and region.kind == "height":
        unit["height"] = "−height in m: larger is lower" if region.params["prefer"] == "low" else "m"
    bar.set_label(f"{description} at each waypoint ({unit.get(region.kind if region else '', 'per waypoint')})",
                  fontsize=8)
    text = textwrap.wrap(f'Robot: "{explanation.sentence}"', 150) + textwrap.wrap(pair.sentence, 150)
    fig.suptitle("\n".join(text), fontsize=9)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
