"""Drawing a tab's scene: the table, the labelled objects, the targets and the start, the arm and the cup's
gizmo; the markers that say where the cup is; and in a Visual condition the robot's explanation (its trace,
coloured by the uncertain feature, and the region where the feature counts)."""

from __future__ import annotations

import numpy as np

from ..takes import object_words
from .drag import GIZMO_LIFT, MAX_LIFT
from .model import ArmSession, place, reshape

GIZMO_SCALE = 0.2  # metres: the gizmo's arrows (drei's PivotControls scale)
BLUE, GREEN = (40, 110, 220), (30, 170, 70)
GOLD = (235, 165, 0)  # the chosen target, unlike the others' blue and the green of the target the cup is at
BEYOND = (220, 50, 40)  # the sign that the cup cannot follow the handle there
#: the explanation's colour scale from the feature's low end to its high end (ColorBrewer's RdYlBu: red, pale
#: yellow, blue, which stay apart for the common colour blindnesses); the page's legend draws the same three
SCALE = np.array([(215, 48, 39), (254, 224, 144), (69, 117, 180)], dtype=float)
REGION = (240, 130, 40)  # the region where the feature counts: translucent orange, unlike the targets' blue
TRACE_WIDTH = 0.008  # metres: the trace's thickness; its waypoints are dots twice as wide
#: where the cup is, under its raised gizmo: a plumb line from the gizmo's centre through the cup to the table, and
#: the cup's shadow on the table (smaller than a target's disc, so that the shadow inside the disc reads "there")
PLUMB, SHADOW = (70, 70, 80), (40, 40, 50)
SHADOW_RADIUS = 0.015  # metres
#: the cup's footprint: a ring on the table round the point under the cup, twice as wide as a target's disc, so that
#: a target's disc lies wholly inside it exactly when the cup is over the disc's centre within the target tolerance.
#: From the default camera the cup (8 cm across) hides the plumb line's lower part and most of the shadow, and with
#: the plumb line on the disc the cup still landed 4 cm short of or past the target; the ring's sides show either side
#: of the cup
FOOTPRINT, FOOTPRINT_WIDTH = (20, 20, 25), 0.005


#: the targets' letters drawn as meshes (5 by 7 glyphs, one square a cell) on a white box, not as viser's labels:
#: viser 1.1.1 rasterises a label's glyphs into an atlas a few per frame and draws a group of labels only once all of
#: them are in, so under software rendering (Chromium with swiftshader) the letters came seconds after the scene; a
#: mesh comes with the scene (a picture would need ``blob:`` images, which the 3D view's page does not allow)
GLYPHS = {
    "A": (" ### ", "#   #", "#   #", "#####", "#   #", "#   #", "#   #"),
    "B": ("#### ", "#   #", "#   #", "#### ", "#   #", "#   #", "#### "),
    "C": (" ### ", "#   #", "#    ", "#    ", "#    ", "#   #", " ### "),
    "D": ("#### ", "#   #", "#   #", "#   #", "#   #", "#   #", "#### "),
    "E": ("#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#####"),
    "F": ("#####", "#    ", "#    ", "#### ", "#    ", "#    ", "#    "),
    "G": (" ### ", "#   #", "#    ", "# ###", "#   #", "#   #", " ####"),
    "H": ("#   #", "#   #", "#   #", "#####", "#   #", "#   #", "#   #"),
}
LETTER_HEIGHT = 0.045  # metres: a letter's white box on the table (9 glyph cells: the glyph's 7 and a margin)
LETTER_WIDTH = LETTER_HEIGHT * 7 / 9
INK = (25, 30, 40)
#: viser's labels for "At C", the target the cup is at, in an atlas bucket of their own (12 px times this rounds up
#: to 32 px, the objects' labels at 1.3 to 16 px): their glyphs never hold back the objects' labels
AT_SCALE = 1.4


def letter_mesh(letter: str) -> tuple[np.ndarray, np.ndarray]:
    """A target's letter as a flat mesh, (n, 3) vertices and (m, 3) faces, in its box's frame (x right, y up, centred
    on the box, z up out of the table): a square for each inked cell of its glyph."""
    cell = LETTER_HEIGHT / 9
    rows, cols = np.nonzero(np.array([[c == "#" for c in row] for row in GLYPHS[letter]]))
    left, top = (cols - 2.5) * cell, (3.5 - rows) * cell
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, -1.0], [0.0, -1.0]]) * cell
    xy = np.stack([left, top], axis=1)[:, None, :] + corners[None]
    vertices = np.column_stack([xy.reshape(-1, 2), np.zeros(4 * len(rows))])
    first = 4 * np.arange(len(rows))[:, None]
    faces = np.vstack([first + [0, 2, 1], first + [0, 3, 2]])  # counter-clockwise seen from above
    return vertices, faces


def trace_colours(values, low: float | None = None, high: float | None = None) -> np.ndarray:
    """(n, 3) RGB colours (0-255) of a feature's values on :data:`SCALE`: ``low`` red, ``high`` blue, between
    them through pale yellow (by default the values' own range; a flat trace is all yellow)."""
    v = np.asarray(values, dtype=float)
    low = float(np.min(v)) if low is None else float(low)
    high = float(np.max(v)) if high is None else float(high)
    x = np.clip((v - low) / (high - low), 0.0, 1.0) if high > low else np.full(v.shape, 0.5)
    return np.stack([np.interp(x, [0.0, 0.5, 1.0], SCALE[:, c]) for c in range(3)], axis=-1).round()


def path_segments(points: np.ndarray) -> np.ndarray:
    """(n, k) points as the (n - 1, 2, k) segments of the path through them."""
    return np.stack([points[:-1], points[1:]], axis=1)


def _clip_to_box(polygon: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The part of a convex (n, 2) polygon inside the box ``low``-``high`` (Sutherland-Hodgman, one edge of
    the box at a time); fewer than 3 points when they do not overlap."""
    for axis, bound, sign in ((0, low[0], 1), (0, high[0], -1), (1, low[1], 1), (1, high[1], -1)):
        if len(polygon) == 0:
            break
        nxt = np.roll(polygon, -1, axis=0)
        a, b = sign * (polygon[:, axis] - bound), sign * (nxt[:, axis] - bound)
        out = []
        for p, q, da, db in zip(polygon, nxt, a, b):
            if da >= 0:
                out.append(p)
            if (da >= 0) != (db >= 0):
                out.append(p + (q - p) * da / (da - db))
        polygon = np.array(out).reshape(-1, 2)
    return polygon


class Scene:
    """Drawing the scene: a part of :class:`~asqrl.study.arm.view.ArmView`."""

    def _build(self, participant: int, client) -> None:
        """The scene of one browser tab: the table, the labelled objects, the targets and the start on the table,
        the arm and the cup's gizmo, seen from :meth:`default_camera`.

        The gizmo has its arrows (one axis each), its plane squares (the one between the red and green arrows
        moves the cup over the table, height kept) and its rings (tilt), turned to face the default camera
        (:meth:`_gizmo_wxyz`); it is drawn over the arm (``depth_test=False``), so the gripper hides none of it,
        :data:`~asqrl.study.arm.drag.GIZMO_LIFT` above the cup (clear of a target's disc and letter when the cup
        is at it), and at the end of every drag it goes back above the cup, wherever the arm could take the cup.
        Under the gizmo a plumb line runs down through the cup to the table, and the cup's shadow on the table
        follows the cup (:meth:`_plumb`): the gizmo floats above the cup, and what lands on a target is the cup.
        From the default camera the cup hides the line's lower part and most of the shadow, so a ring twice as wide
        as a target's disc lies on the table round the point under the cup (its footprint): the cup is over a
        target's place on the table when the target's disc lies inside the ring.
        The targets' markers are drawn as they are now (the chosen one gold from the first frame), and a sign,
        hidden until the cup cannot follow the handle (:meth:`_sign`). The tab's signs (``session.signs``) are the
        sign's ball and label, the plumb line, the shadow and the footprint.
        """
        session = self.session(participant)
        client.gui.configure_theme(control_layout="floating", control_width="small", show_logo=False,
                                   show_share_button=False)
        self._aim(client)
        scene, sc = client.scene, self.scene
        scene.add_box("/table", color=(200, 180, 150), dimensions=(*sc.table_size, sc.table_thickness),
                      position=(*sc.table_center, sc.table_top - sc.table_thickness / 2))
        for name, obj in sc.objects.items():
            self._add_object(scene, name, obj)
        with session.lock:
            q, up, chosen = session.q.copy(), session.up.copy(), session.chosen
        shown = self._shows(q, chosen)  # the markers drawn as they are now: the chosen target from the first frame
        marks, letters = {}, {}
        for name, xyz in sc.endpoints.targets.items():
            *mark, letters[name] = self._add_marker(scene, f"/targets/{name}", np.asarray(xyz, dtype=float),
                                                    *_style(name, shown))
            marks[name] = tuple(mark)
        start = self._add_marker(scene, "/start", self._start_position(), GREEN, 1.0, "start", False, shown[1])[2]
        sign = (scene.add_icosphere("/beyond", radius=0.025, color=BEYOND, opacity=0.5, visible=False),
                # larger than the other labels, so in an atlas of its own (viser rasterises each atlas's glyphs
                # before it draws any of its labels): its letters never hold back the targets' and objects' labels
                scene.add_label("/beyond-label", "Out of reach", font_screen_scale=1.4, anchor="bottom-center",
                                visible=False))
        frames = self.model.add_to(scene, q)
        with session.lock:
            grab = session.grab and not session.playing
        gizmo = scene.add_transform_controls("/cup", scale=GIZMO_SCALE, line_width=3.0, depth_test=False,
                                             position=self._handle(q), wxyz=tuple(self._gizmo_wxyz(q, up)),
                                             visible=grab)
        plumb, shadow = self._plumb(q)
        ring = self._footprint_ring()
        sign += (scene.add_line_segments("/cup-plumb", points=plumb, colors=np.full(plumb.shape, PLUMB, dtype=np.uint8),
                                         thickness=0.003, visible=grab),
                 scene.add_cylinder("/cup-shadow", radius=SHADOW_RADIUS, height=0.002, color=SHADOW, opacity=0.6,
                                    position=shadow),
                 scene.add_line_segments("/cup-footprint", points=ring,
                                         colors=np.full(ring.shape, FOOTPRINT, dtype=np.uint8),
                                         thickness=FOOTPRINT_WIDTH, position=_footprint(shadow)))

        async def dragged(event, s=session) -> None:  # async: viser awaits it on its loop, no thread of its pool
            self._dragged(s, event.target, event.phase)

        gizmo.on_update(dragged)
        with session.lock:
            session.clients[client.client_id] = (client, frames, gizmo)
            session.marks[client.client_id] = (marks, start, letters)
            session.signs[client.client_id] = sign
            self._mark((marks, start, letters), shown, self._shows(session.q, session.chosen))
            self._draw_explanation(client, session)
            self._draw_trail(client, session)  # a take recorded or held: its path, in a tab opened (again) now
        if client.client_id not in self.server.get_clients():  # the tab closed while its scene was built
            with session.lock:
                session.clients.pop(client.client_id, None)
                session.marks.pop(client.client_id, None)
                session.signs.pop(client.client_id, None)
                session.drawn.pop(client.client_id, None)
                session.trails.pop(client.client_id, None)

    def _plumb(self, q: np.ndarray) -> tuple[np.ndarray, tuple[float, float, float]]:
        """Where the cup is with the arm at ``q``, drawn under its gizmo (which floats :data:`GIZMO_LIFT` above it):
        the plumb line's one segment (1, 2, 3) from the gizmo's centre down to the table, and the cup's shadow's
        centre on the table. Aimed by the gizmo alone, the cup landed 10 cm short of a target's disc."""
        cup = self._tool(q)
        top = self.scene.table_top
        return (np.array([[cup + [0.0, 0.0, GIZMO_LIFT], [cup[0], cup[1], top]]]),
                (float(cup[0]), float(cup[1]), top + 0.005))  # over the targets' discs (0.004 m thick)

    def _footprint_ring(self) -> np.ndarray:
        """The cup's footprint ring (n, 2, 3) round its own origin, twice the target tolerance's radius."""
        angle = np.linspace(0.0, 2 * np.pi, 65)
        return path_segments(2 * self.tolerance * np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=1))

    def _show(self, session: ArmSession, q: np.ndarray, move_gizmo: bool = False) -> None:
        poses = self.model.poses(q) if session.clients else []
        plumb, shadow = self._plumb(q) if session.clients else (None, None)
        for key, (client, frames, gizmo) in list(session.clients.items()):
            with client.atomic():  # one wake-up of viser's event loop for the arm, not one per frame
                self.model.pose(frames, poses)
                if move_gizmo:
                    gizmo.position, gizmo.wxyz = self._handle(q), tuple(self._gizmo_wxyz(q))
                signs = session.signs.get(key)
                if signs is not None:  # the plumb line, the shadow and the footprint follow the cup
                    reshape(signs[2], plumb)
                    place(signs[3], position=shadow)
                    place(signs[4], position=_footprint(shadow))
        if move_gizmo:  # the arm was put somewhere (the start, a playback): its tilt is the one asked from now on
            session.up = self._tool_pose(q)[1][:, "xyz".index(self.scene.upright)]
            session.missed = None
            if session.beyond:
                self._sign(session, None)
        self._restyle(session, self._shows(q, session.chosen))

    def _restyle(self, session: ArmSession, shows: tuple) -> None:
        """Every tab's markers to show ``shows`` (see :meth:`_shows`), where that differs from what they show."""
        if shows != session.shown:  # the cup arrived at a target or left one, or left the start or came back
            for tab in list(session.marks.values()):
                self._mark(tab, session.shown, shows)
            session.shown = shows

    def choose(self, participant: int, target: str | None) -> None:
        """The target the participant chose for the demonstrations now (None: none yet, or not demonstrating):
        every tab of their view shows it in gold, with a ring, in the tabs opened later from their first frame."""
        session = self.session(participant)
        with session.lock:
            session.chosen = target if target in self.scene.endpoints.targets else None
            self._restyle(session, self._shows(session.q, session.chosen))

    def _sign(self, session: ArmSession, where: np.ndarray | None) -> None:
        """Show, in every tab, that the cup cannot follow the handle to ``where`` (a red ball there, labelled), or
        hide the sign (None). The caller holds the session's lock."""
        shown = where is not None
        for ball, label, *_ in list(session.signs.values()):
            if shown:
                ball.position, label.position = tuple(where), tuple(where + [0.0, 0.0, 0.03])
            if shown != session.beyond:  # one message each way, not one an update
                ball.visible = label.visible = shown
        session.beyond = shown

    def explain(self, participant: int, visual: dict | None) -> bool:
        """Show ``visual`` (the view's ``"visual"`` payload; None: nothing) in every tab of the participant's
        scene, and in those opened later; returns whether it changed what the scene shows."""
        session = self.session(participant)
        with session.lock:
            if visual == session.visual:
                return False
            session.visual = visual
            for client, _, _ in list(session.clients.values()):
                self._draw_explanation(client, session)
            return True

    def grabbable(self, participant: int, on: bool) -> None:
        """Show the cup's handles in every tab (``on``: a screen where the cup is dragged) or hide them (the
        robot's request: nothing to drag there, and the handles would hide the start of its trace)."""
        session = self.session(participant)
        with session.lock:
            session.grab = on
            self._handles(session, on and not session.playing)

    @staticmethod
    def _handles(session: ArmSession, visible: bool) -> None:
        """Show or hide the cup's gizmo and its plumb line in every tab (the caller holds the session's lock); the
        cup's shadow stays."""
        for key, (_, _, gizmo) in list(session.clients.items()):
            gizmo.visible = visible
            signs = session.signs.get(key)
            if signs is not None:
                signs[2].visible = visible

    def _draw_explanation(self, client, session: ArmSession) -> None:
        """Draw the session's explanation in one tab's scene, replacing what was drawn there before (the caller
        holds the session's lock): the trace, coloured point by point (:func:`trace_colours`), and the region."""
        for handle in session.drawn.pop(client.client_id, {}).values():
            handle.remove()
        visual = session.visual
        if not visual:
            return
        scene, drawn = client.scene, {}
        trace = visual.get("trace") or {}
        points = np.asarray(trace.get("points") or [], dtype=float).reshape(-1, 3)
        if len(points) >= 2:
            values = np.asarray(trace.get("values") or [], dtype=float)
            colours = (trace_colours(values, trace.get("low"), trace.get("high")) if len(values) == len(points)
                       else np.tile(SCALE[1], (len(points), 1))).astype(np.uint8)
            drawn["trace"] = scene.add_line_segments("/explanation/trace", path_segments(points), path_segments(colours),
                                                     thickness=TRACE_WIDTH)
            drawn["dots"] = scene.add_point_cloud("/explanation/trace-dots", points, colours,
                                                  point_size=2.5 * TRACE_WIDTH, point_shape="circle")
        drawn.update(self._draw_region(scene, visual.get("region") or {}))
        session.drawn[client.client_id] = drawn

    def _draw_region(self, scene, region: dict) -> dict:
        """The region where the feature counts (:func:`asqrl.explanation.visual_payload`'s ``region``), translucent:
        a distance's cap around its object as the part of the table within it (in the table's plane; a ball for
        a distance in 3D; nothing when uncapped), a height's band as a slab over the table; nothing for a tilt
        (the trace's colours show it)."""
        sc, kind = self.scene, region.get("kind")
        top = sc.table_top + 0.003
        if kind == "distance" and region.get("centre") is not None and region.get("radius"):
            centre, radius = np.asarray(region["centre"], dtype=float), float(region["radius"])
            if not np.isfinite(radius):
                return {}
            if region.get("plane", "xy") != "xy":
                return {"region": scene.add_icosphere("/explanation/region", radius=radius, color=REGION,
                                                      opacity=0.18, position=tuple(centre))}
            angle = np.linspace(0.0, 2 * np.pi, 97)[:-1]
            circle = centre[:2] + radius * np.stack([np.cos(angle), np.sin(angle)], axis=1)
            polygon = _clip_to_box(circle, sc.table_center - sc.table_size / 2, sc.table_center + sc.table_size / 2)
            if len(polygon) < 3:
                return {}
            flat = np.column_stack([polygon, np.full(len(polygon), top)])
            middle = np.array([*polygon.mean(axis=0), top])
            n = len(flat)
            faces = np.column_stack([np.full(n, n), np.arange(n), (np.arange(n) + 1) % n])
            ring = np.stack([flat, np.roll(flat, -1, axis=0)], axis=1)
            return {"region": scene.add_mesh_simple("/explanation/region", np.vstack([flat, middle]), faces,
                                                    color=REGION, opacity=0.28, side="double"),
                    "edge": scene.add_line_segments("/explanation/region-edge", ring,
                                                    np.full(ring.shape, REGION, dtype=np.uint8), thickness=0.004)}
        if kind == "height" and region.get("band"):  # the band above the table top ("top") where paths start and end
            low = float(region.get("top", sc.table_top))
            high = min(low + float(region["band"]), sc.table_top + MAX_LIFT)
            return {"region": scene.add_box("/explanation/region", color=REGION, opacity=0.15,
                                            dimensions=(*sc.table_size, high - low),
                                            position=(*sc.table_center, (low + high) / 2))}
        return {}

    def _label(self, name: str) -> str:
        """What the robot calls an object (:func:`asqrl.study.takes.object_words`)."""
        return object_words(self.scene.features, name)

    def _add_object(self, scene, name: str, obj) -> None:
        """One object of the scene, labelled with the robot's words for it; a person is a body and a head."""
        size = np.asarray(obj.size, dtype=float)
        base = np.asarray(obj.position, dtype=float)
        color = tuple(int(255 * c) for c in obj.color)
        if obj.shape == "person":  # legs, a shirt with arms, a head: someone standing, shoulders along the wider side
            h, wide = size[2], int(size[1] > size[0])
            across = np.eye(3)[wide]
            legs, torso, head = 0.47 * h, 0.32 * h, 0.065 * h
            shirt = (70, 120, 180)
            scene.add_box(f"/objects/{name}/legs", color=(60, 65, 80), dimensions=tuple(size * [0.55, 0.55, 0.0]
                                                                                        + [0.0, 0.0, legs]),
                          position=tuple(base + [0.0, 0.0, legs / 2]))
            scene.add_box(f"/objects/{name}/torso", color=shirt, dimensions=tuple(size * [0.7, 0.7, 0.0]
                                                                                  + [0.0, 0.0, torso]),
                          position=tuple(base + [0.0, 0.0, legs + torso / 2]))
            arm = np.array([0.07, 0.07, 0.85 * torso])
            for sign in (-1, 1):
                scene.add_box(f"/objects/{name}/arm{sign + 1}", color=shirt, dimensions=tuple(arm),
                              position=tuple(base + sign * (0.35 * size[wide] + 0.045) * across
                                             + [0.0, 0.0, legs + torso - arm[2] / 2]))
            top = legs + torso
            scene.add_icosphere(f"/objects/{name}/head", radius=head, color=color,
                                position=tuple(base + [0.0, 0.0, top + 1.1 * head]))
            label, anchor = base + [0.0, 0.0, top + 2.3 * head], "bottom-center"
        else:
            scene.add_box(f"/objects/{name}", color=color, dimensions=tuple(size),
                          position=tuple(base + [0.0, 0.0, size[2] / 2]))
            label, anchor = base + [0.0, 0.0, size[2] + 0.005], "center-center"  # on it: clear of the targets' letters
        scene.add_label(f"/objects/{name}-label", self._label(name), position=tuple(label), font_screen_scale=1.3,
                        anchor=anchor)

    def _add_marker(self, scene, path: str, xyz: np.ndarray, color, scale: float, text: str, ring: bool,
                    labelled: bool = True) -> tuple:
        """A place the cup goes: a sphere where the cup's tool point would be, a disc of the target's tolerance on
        the table under it (seen from any view, never hidden under the arm), a stem between them, its letter on the
        table in front of the disc (above the sphere, it would cover the objects' labels: :meth:`_letter`, or a
        label for a name with no glyph), a label there that reads "At C" while the cup is at it (in the letter's
        place), and a ring around the disc, shown while it is the chosen target; drawn as :func:`_style` says
        (colour, the sphere's scale, the label's text and the ring). Returns the sphere, disc, label, ring and the
        letter (None where the label is the letter)."""
        floor = np.array([xyz[0], xyz[1], 0.002])
        sphere = scene.add_icosphere(path, radius=0.014, color=color, position=tuple(xyz))
        sphere.scale = scale
        disc = scene.add_cylinder(f"{path}-disc", radius=self.tolerance, height=0.004, color=color, opacity=0.55,
                                  position=tuple(floor))
        scene.add_cylinder(f"{path}-stem", radius=0.002, height=max(xyz[2], 1e-3), color=color,
                           position=tuple((floor + xyz) / 2))
        angle = np.linspace(0.0, 2 * np.pi, 49)
        circle = floor + [0.0, 0.0, 0.002] + (self.tolerance + 0.012) * np.stack(
            [np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=1)
        halo = scene.add_line_segments(f"{path}-ring", path_segments(circle),
                                       np.full((len(angle) - 1, 2, 3), GOLD, dtype=np.uint8), thickness=0.006,
                                       visible=ring)
        back = self._view_axes()[0]
        toward = back * [1.0, 1.0, 0.0] / np.linalg.norm(back[:2])  # in the default view, the label hangs below
        letter = text.removeprefix("At ")
        picture = self._letter(scene, path, floor, toward, letter, text == letter) if labelled else None
        label = scene.add_label(f"{path}-label", text, position=tuple(floor + (self.tolerance + 0.005) * toward),
                                font_screen_scale=1.3 if picture is None else AT_SCALE, anchor="top-center",
                                visible=labelled and (picture is None or text != letter))
        return sphere, disc, label, halo, picture

    def _letter(self, scene, path: str, floor: np.ndarray, toward: np.ndarray, letter: str, visible: bool):
        """A target's letter lying on the table in front of its disc and ring, upright from the default camera: a
        white box and the glyph's mesh on it (:func:`letter_mesh`), under one frame; None for a name with no glyph,
        which keeps viser's label."""
        if letter not in GLYPHS:
            return None
        centre = floor + [0.0, 0.0, 0.002] + (self.tolerance + 0.014 + LETTER_HEIGHT / 2) * toward
        yaw = np.arctan2(toward[0], -toward[1])  # the letter's up (its y axis) away from the camera
        frame = scene.add_frame(f"{path}-letter", show_axes=False, position=tuple(centre),
                                wxyz=(np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)), visible=visible)
        scene.add_box(f"{path}-letter/box", color=(255, 255, 255), dimensions=(LETTER_WIDTH, LETTER_HEIGHT, 0.002),
                      cast_shadow=False)
        vertices, faces = letter_mesh(letter)
        scene.add_mesh_simple(f"{path}-letter/ink", vertices + [0.0, 0.0, 0.0012], faces, color=INK,
                              cast_shadow=False, receive_shadow=False)
        return frame

    def _shows(self, q: np.ndarray, chosen: str | None = None) -> tuple[str | None, bool, str | None]:
        """What the markers show with the arm at ``q``: the target the cup is at, the start's label, shown only once
        the cup's gizmo has left it (until then the gizmo marks the start, and the label would hide it), and the
        chosen target."""
        return (self._at(q), bool(np.linalg.norm((self._tool(q) - self._start_position())[:2]) > GIZMO_SCALE),
                chosen)

    @staticmethod
    def _mark(tab: tuple, was: tuple, now: tuple) -> None:
        """Change one tab's markers from showing ``was`` to ``now`` (see :meth:`_shows` and :func:`_style`)."""
        marks, start, letters = tab
        for name in {was[0], now[0], was[2], now[2]} & set(marks):
            style = _style(name, now)
            if style != _style(name, was):
                sphere, disc, label, ring = marks[name]
                sphere.color, disc.color, sphere.scale, label.text, ring.visible = style[0], *style
                if letters.get(name) is not None:  # the letter's picture, unless the label reads "At C"
                    label.visible = name == now[0]
                    letters[name].visible = not label.visible
        if was[1] != now[1]:
            start.visible = now[1]


def _footprint(shadow: tuple[float, float, float]) -> tuple[float, float, float]:
    """Where the cup's footprint ring sits: round the shadow, just over it and over a chosen target's ring."""
    return shadow[0], shadow[1], shadow[2] + 0.003


def _style(name: str, shows: tuple) -> tuple:
    """How target ``name``'s marker is drawn when the markers show ``shows`` (:meth:`Scene._shows`): its colour,
    its sphere's scale, its label and whether its ring shows. The target the cup is at is green, larger and
    labelled "At C"; the chosen one is gold and ringed; the rest are blue."""
    at, chosen = name == shows[0], name == shows[2]
    return (GREEN if at else GOLD if chosen else BLUE, 1.6 if at else 1.3 if chosen else 1.0,
            f"At {name}" if at else name, chosen)
