"""Seeing the target: in the default view, at 1280×800 and 1366×768, the cup's gizmo is never drawn over the target's
disc and letter when the cup arrives, nor over its letter (and most of its disc) while the cup approaches.

Checked from projected screen positions, in numpy: the default camera's pinhole projection (its position, look-at,
vertical field of view and the 3D view's size in pixels), and the gizmo as viser 1.1.1 draws it (drei's
``PivotControls``: an arrow along each axis, a square in each plane between two axes, from 1/7·1.7 − 0.1125 to
1/7·1.7 + 0.1125 of the scale along both, and a quarter ring of radius 0.65 of the scale in each plane; lines
3 px wide); a target's letter as its white box lying on the table, and "At C" as viser lays a label out (a 12 px em
times its font scale, anchored at its top centre, padded by a fifth of its line height)."""

import numpy as np
import pytest

pytest.importorskip("viser")

from asqrl.study.arm.camera import CAMERA_FOV  # noqa: E402
from asqrl.study.arm.drag import GIZMO_LIFT, _rotation  # noqa: E402
from asqrl.study.arm.scene import AT_SCALE, GIZMO_SCALE, GLYPHS, LETTER_HEIGHT, LETTER_WIDTH  # noqa: E402

#: the 3D view's size in pixels on the study page (the #view frame's box with the arm shown, measured in Chromium
#: with the page's stylesheet) for the two screens the study is laid out for
VIEWS = {"1280x800": (836, 660), "1366x768": (922, 628)}
LINE_PX = 3.0  # the gizmo's line width (scene.py gives viser line_width=3)


@pytest.fixture(scope="module")
def view():
    from asqrl.envs import get_environment
    from asqrl.study.arm import ArmView

    arm_view = ArmView(get_environment("franka", pairs=60).arm)
    yield arm_view
    arm_view.close()


def projector(view, width: int, height: int):
    """The default camera's projection of (n, 3) world points to (n, 2) pixels (x right, y down)."""
    position, look_at = view.default_camera(width / height)
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    focal = (height / 2) / np.tan(CAMERA_FOV / 2)

    def project(points):
        r = np.asarray(points, dtype=float) - position
        depth = r @ forward
        return np.stack([width / 2 + focal * (r @ right) / depth, height / 2 - focal * (r @ up) / depth], axis=-1)
    return project


def gizmo_points(scale: float) -> np.ndarray:
    """Dense points on everything the gizmo draws, in its own frame: the arrows with their cones, the plane squares
    (filled), the quarter rings."""
    axes, parts = np.eye(3), []
    t = np.linspace(0.0, 1.0, 400)[:, None]
    for a in axes:
        other = np.cross(a, [0.3, 0.5, 0.7])
        other /= np.linalg.norm(other)
        k, turn = np.linspace(0.0, 1.0, 20)[:, None, None], np.linspace(0.0, 2 * np.pi, 24)[None, :, None]
        cone = (0.8 + 0.2 * k) * scale * a + (1 - k) * scale / 20 * (np.cos(turn) * other
                                                                     + np.sin(turn) * np.cross(a, other))
        parts += [t * 0.8 * scale * a, cone.reshape(-1, 3)]
    side = np.linspace(-0.1125, 0.1125, 40) * scale
    quarter = np.linspace(0.0, np.pi / 2, 300)[:, None]
    for i, j in ((0, 1), (2, 0), (1, 2)):
        centre = (axes[i] + axes[j]) * 1.7 / 7 * scale
        parts.append((centre + side[:, None, None] * axes[i] + side[None, :, None] * axes[j]).reshape(-1, 3))
        parts.append(0.65 * scale * (np.cos(quarter) * axes[i] + np.sin(quarter) * axes[j]))
    return np.vstack(parts)


def drawn(pixels: np.ndarray, width: int, height: int) -> np.ndarray:
    """The (height, width) pixels the gizmo's points cover, lines as wide as drawn."""
    image = np.zeros((height, width), dtype=bool)
    reach = int(np.ceil(LINE_PX / 2))
    p = np.round(pixels).astype(int)
    for dx in range(-reach + 1, reach):
        for dy in range(-reach + 1, reach):
            x, y = p[:, 0] + dx, p[:, 1] + dy
            keep = (x >= 0) & (x < width) & (y >= 0) & (y < height)
            image[y[keep], x[keep]] = True
    return image


_MARKERS: dict = {}


def marker(view, screen: str, name: str, text: str) -> tuple[np.ndarray, np.ndarray]:
    """The (n, 2) pixels (x, y) of target ``name``'s disc on the table and of its letter (``text`` its name) or
    its label showing ``text`` ("At C")."""
    from scipy.spatial import Delaunay

    key = (id(view), screen, name, text)
    if key in _MARKERS:
        return _MARKERS[key]
    width, height = VIEWS[screen]
    project = projector(view, width, height)
    xyz = np.asarray(view.scene.endpoints.targets[name], dtype=float)
    floor = np.array([xyz[0], xyz[1], 0.002])
    turn = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    rim = project(floor + view.tolerance * np.stack([np.cos(turn), np.sin(turn), np.zeros_like(turn)], axis=1))
    low, high = np.floor(rim.min(axis=0)).astype(int), np.ceil(rim.max(axis=0)).astype(int)
    ys, xs = np.mgrid[low[1]:high[1] + 1, low[0]:high[0] + 1]
    pixels = np.stack([xs.ravel(), ys.ravel()], axis=1)
    centre = project(floor[None])[0]
    # inside the projected rim (a convex outline): on the centre's side of every edge
    edges = np.roll(rim, -1, axis=0) - rim
    side = lambda p: edges[:, 0] * (p[..., 1, None] - rim[:, 1]) - edges[:, 1] * (p[..., 0, None] - rim[:, 0])  # noqa: E731
    disc = pixels[np.all(side(pixels) * np.sign(side(centre)) >= 0, axis=1)]
    back = view._view_axes()[0]
    toward = back * [1.0, 1.0, 0.0] / np.linalg.norm(back[:2])
    if text in GLYPHS:  # the letter's white box lying on the table (scene.py's _letter), its projected outline
        centre = floor + [0.0, 0.0, 0.002] + (view.tolerance + 0.014 + LETTER_HEIGHT / 2) * toward
        across = np.cross(toward, [0.0, 0.0, 1.0])
        corners = project(centre + np.array([[sx * LETTER_WIDTH / 2, sy * LETTER_HEIGHT / 2] for sx, sy in
                                             ((-1, -1), (1, -1), (1, 1), (-1, 1))]) @ np.stack([across, toward]))
        low, high = np.floor(corners.min(axis=0)).astype(int), np.ceil(corners.max(axis=0)).astype(int)
        ys, xs = np.mgrid[low[1]:high[1] + 1, low[0]:high[0] + 1]
        grid = np.stack([xs.ravel(), ys.ravel()], axis=1)
        label = grid[Delaunay(corners).find_simplex(grid) >= 0]
    else:  # viser's label, "At C": anchored at its top centre
        em = 12 * AT_SCALE
        top = project((floor + (view.tolerance + 0.005) * toward)[None])[0]
        line = 1.2 * em
        box_w, box_h = 0.65 * em * len(text) + 0.2 * line, 1.2 * line
        ys, xs = np.mgrid[int(top[1]):int(np.ceil(top[1] + box_h)) + 1,
                          int(top[0] - box_w / 2):int(np.ceil(top[0] + box_w / 2)) + 1]
        label = np.stack([xs.ravel(), ys.ravel()], axis=1)
    _MARKERS[key] = disc, label
    return disc, label


def covered(view, screen: str, name: str, cup: np.ndarray, text: str, scale: float = GIZMO_SCALE,
            lift: float = GIZMO_LIFT) -> tuple[float, float]:
    """The shares of target ``name``'s disc and letter the gizmo (``scale``, ``lift`` above the cup) covers with the
    cup at ``cup``."""
    width, height = VIEWS[screen]
    rotation = _rotation(view._gizmo_wxyz(view.start_q, np.array([0.0, 0.0, 1.0])))
    gizmo = drawn(projector(view, width, height)(cup + [0.0, 0.0, lift] + gizmo_points(scale) @ rotation.T),
                  width, height)
    return tuple(float(gizmo[p[:, 1].clip(0, height - 1), p[:, 0].clip(0, width - 1)].mean())
                 for p in marker(view, screen, name, text))


@pytest.mark.parametrize("screen", list(VIEWS))
def test_at_the_target_neither_its_disc_nor_its_letter_is_under_the_gizmo(view, screen):
    for name, xyz in view.scene.endpoints.targets.items():
        disc, letter = covered(view, screen, name, np.asarray(xyz, dtype=float), f"At {name}")
        assert disc == 0 and letter == 0, (name, disc, letter)
        # 2 cm off it (within the tolerance) along the row of targets, towards the robot or up: a line may graze it
        for offset in ([0.0, 0.02, 0.0], [0.0, -0.02, 0.0], [-0.02, 0.0, 0.0], [0.0, 0.0, 0.02]):
            disc, letter = covered(view, screen, name, np.asarray(xyz) + offset, f"At {name}")
            assert disc <= 0.05 and letter == 0, (name, offset, disc, letter)


@pytest.mark.parametrize("screen", list(VIEWS))
def test_while_the_cup_approaches_the_letter_stays_clear_and_most_of_the_disc(view, screen):
    """The cup 5 to 15 cm from the target, come from the robot's side or along the row of targets, at the target's
    height or 10 cm above it."""
    worst = 0.0
    for name, xyz in view.scene.endpoints.targets.items():
        for distance in (0.05, 0.1, 0.15):
            for bearing in np.radians([90, 135, 180, 225, 270]):  # 180: from the robot's side
                for rise in (0.0, 0.1):
                    cup = np.asarray(xyz) + [distance * np.cos(bearing), distance * np.sin(bearing), rise]
                    disc, letter = covered(view, screen, name, cup, name)
                    assert letter == 0, (name, distance, np.degrees(bearing), rise, letter)
                    worst = max(worst, disc)
    assert worst <= 1 / 3, worst


def test_the_gizmo_as_it_was_covered_the_disc_at_the_target(view):
    """The check can fail: the 0.26 m gizmo on the cup itself (7231ea6) lay over the disc at every target."""
    for name, xyz in view.scene.endpoints.targets.items():
        disc, _ = covered(view, "1280x800", name, np.asarray(xyz, dtype=float), f"At {name}", scale=0.26, lift=0.0)
        assert disc > 0.5, (name, disc)


# -- where the cup lands: its footprint on the table ------------------------------------------------------------
#: the cup as the URDF draws it round the tool point, upright: a cylinder of radius 4 cm from 7 cm below the tool point
#: to 3 cm above it; above it the hand (a 20 cm box), taken as a cylinder of its half-length's radius
CUP, HAND = (0.04, -0.07, 0.03), (0.1, 0.043, 0.103)
MISSES = ([0.045, 0.0, 0.0], [-0.045, 0.0, 0.0], [0.0, 0.045, 0.0], [0.0, -0.045, 0.0])  # the refused takes' 4-4.5 cm


def hidden(view, screen: str, cup: np.ndarray):
    """Whether (n, 2) pixels are hidden, with the cup at ``cup``, behind the cup and its hand (their projected
    convex outlines) or under the gizmo (drawn over everything)."""
    from scipy.spatial import Delaunay

    width, height = VIEWS[screen]
    project = projector(view, width, height)
    turn = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
    rim = np.stack([np.cos(turn), np.sin(turn), np.zeros_like(turn)], axis=1)
    solid = [cup + radius * rim + [0.0, 0.0, z] for radius, low, high in (CUP, HAND) for z in (low, high)]
    outlines = [Delaunay(project(np.vstack(solid[k:k + 2]))) for k in (0, 2)]
    rotation = _rotation(view._gizmo_wxyz(view.start_q, np.array([0.0, 0.0, 1.0])))
    gizmo = drawn(project(cup + [0.0, 0.0, GIZMO_LIFT] + gizmo_points(GIZMO_SCALE) @ rotation.T), width, height)

    def behind(pixels: np.ndarray) -> np.ndarray:
        p = np.round(pixels).astype(int)
        return (outlines[0].find_simplex(pixels) >= 0) | (outlines[1].find_simplex(pixels) >= 0) \
            | gizmo[p[:, 1].clip(0, height - 1), p[:, 0].clip(0, width - 1)]
    return behind


def footprint(view, screen: str, cup: np.ndarray) -> np.ndarray:
    """The (n, 2) pixels of the cup's footprint ring as the scene draws it (its segments' ends), the cup at ``cup``."""
    from asqrl.study.arm.scene import _footprint

    centre = _footprint((cup[0], cup[1], view.scene.table_top + 0.005))
    return projector(view, *VIEWS[screen])(view._footprint_ring()[:, 0] + centre)


def sides(pixels: np.ndarray) -> np.ndarray:
    """The leftmost, rightmost and nearest (lowest on the screen) of (n, 2) pixels: where an outline's width and
    place are read."""
    return pixels[[np.argmin(pixels[:, 0]), np.argmax(pixels[:, 0]), np.argmax(pixels[:, 1])]]


@pytest.mark.parametrize("screen", list(VIEWS))
def test_where_the_cup_lands_shows_beside_the_cup_and_a_miss_shows_off_centre(view, screen):
    """With the plumb line on the target's disc the cup still ended 4.1-4.5 cm off: from the default camera the cup
    hides the line's lower part and the shadow. Its footprint ring shows its sides, its near side and most of itself
    beside the cup, at each target and 4.5 cm off it; at the target it lies round the target's disc, clear of it, and
    4.5 cm off, its sides and near side seen are at least 8 px off where they were, beside the disc."""
    from scipy.spatial import Delaunay

    for name, xyz in view.scene.endpoints.targets.items():
        disc = marker(view, screen, name, name)[0]
        at = sides(footprint(view, screen, np.asarray(xyz, dtype=float)))
        for offset in [[0.0, 0.0, 0.0], *MISSES]:
            cup = np.asarray(xyz, dtype=float) + offset
            ring, behind = footprint(view, screen, cup), hidden(view, screen, cup)
            assert not behind(sides(ring)).any(), (name, offset)
            assert behind(ring).mean() <= 0.5, (name, offset, behind(ring).mean())
            if not np.any(offset):  # round the disc: every pixel of the disc inside the ring, none under it
                assert (Delaunay(ring).find_simplex(disc) >= 0).all() and not (Delaunay(disc).find_simplex(ring) >= 0).any()
            else:
                assert np.linalg.norm(sides(ring) - at, axis=1).min() >= 8, (name, offset)


def test_the_shadow_as_it_was_hid_its_sides_behind_the_cup(view):
    """The check can fail: the cup's shadow (3 cm across) showed neither its left nor its right side at any target."""
    from asqrl.study.arm.scene import SHADOW_RADIUS

    turn = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    for name, xyz in view.scene.endpoints.targets.items():
        cup = np.asarray(xyz, dtype=float)
        rim = np.stack([cup[0] + SHADOW_RADIUS * np.cos(turn), cup[1] + SHADOW_RADIUS * np.sin(turn),
                        np.full_like(turn, view.scene.table_top + 0.006)], axis=1)
        seen = sides(projector(view, *VIEWS["1280x800"])(rim))[:2]
        assert hidden(view, "1280x800", cup)(seen).all(), name
