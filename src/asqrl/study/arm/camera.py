"""The camera: the study's default view, computed from the scene file so that it frames whatever the scene holds,
and "Reset view"."""

from __future__ import annotations

import numpy as np

from .model import UP

CAMERA_FOV = 0.6  # vertical field of view, radians: narrow, so that the wide view is not distorted at its sides
#: the default camera (:meth:`ArmView.default_camera`): across the table from the robot, beyond the targets, turned
#: this far towards the side away from the person and looking down this steeply, so that the targets read
#: A to H from left to right and the cup, in front of the arm, shows every handle of its gizmo
CAMERA_SWING = np.radians(15.0)
CAMERA_ELEVATION = np.radians(47.0)
CAMERA_MARGIN = 0.08  # of the view's half-width and half-height, left free around the scene
CAMERA_ASPECT = 1050 / 460  # the study page's 3D view at 1280 pixels wide, until a tab reports its own


class Camera:
    """The camera: a part of :class:`~asqrl.study.arm.view.ArmView`."""

    def default_camera(self, aspect: float = CAMERA_ASPECT) -> tuple[np.ndarray, np.ndarray]:
        """The study's camera (position, look-at) for a view of width/height ``aspect``: the whole table, every
        target with its label, the start, the objects above the table and the arm in its start pose in view.

        Computed from the scene, not fixed: it looks back along the robot's way to the targets (robot base to the
        targets' centre), turned :data:`CAMERA_SWING` towards the side away from the person (or the objects) and
        :data:`CAMERA_ELEVATION` down, and backs off just far enough that every point fits with
        :data:`CAMERA_MARGIN` to spare, centred.
        """
        back, right, up = self._view_axes()
        points = self._framed()
        ty = np.tan(CAMERA_FOV / 2) * (1 - CAMERA_MARGIN)
        tx = ty * float(np.clip(aspect, 0.5, 4.0))
        centre = (points.min(axis=0) + points.max(axis=0)) / 2
        for _ in range(6):  # back off to fit, then centre the picture; a few rounds settle both
            r = points - centre
            near, x, y = r @ back, r @ right, r @ up
            distance = float(np.max(np.maximum(near + np.abs(x) / tx, near + np.abs(y) / ty)))
            depth = distance - near
            u, v = x / depth, y / depth
            centre = centre + distance * (right * (u.max() + u.min()) / 2 + up * (v.max() + v.min()) / 2)
        return centre + distance * back, centre

    def _view_axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The default camera's axes (see :meth:`default_camera`): from the look-at point towards the camera, the
        screen's right and its up, in the world frame."""
        sc = self.scene
        ahead = self._targets().mean(axis=0)[:2]
        ahead = ahead / np.linalg.norm(ahead) if np.linalg.norm(ahead) > 1e-6 else np.array([1.0, 0.0])
        side = np.array([-ahead[1], ahead[0]])
        people = [o.position[:2] for o in sc.objects.values() if o.shape == "person"]
        crowd = np.mean(people or [o.position[:2] for o in sc.objects.values()] or [sc.table_center - side], axis=0)
        if np.dot(crowd - sc.table_center, side) > 0:
            side = -side
        flat = np.cos(CAMERA_SWING) * ahead + np.sin(CAMERA_SWING) * side
        back = np.array([*(np.cos(CAMERA_ELEVATION) * flat), np.sin(CAMERA_ELEVATION)])
        right = np.cross(-back, UP)
        right /= np.linalg.norm(right)
        return back, right, np.cross(right, -back)

    def _targets(self) -> np.ndarray:
        ends = self.scene.endpoints
        return np.array(list(ends.targets.values()) or [self._start_position()], dtype=float)

    def _framed(self) -> np.ndarray:
        """(n, 3) points the default camera shows: table corners, the targets and the start with room for their
        labels, the objects' boxes above the table top, the arm's links at the start."""
        sc = self.scene
        half = sc.table_size / 2
        corners = [[sc.table_center[0] + i * half[0], sc.table_center[1] + j * half[1], sc.table_top]
                   for i in (-1, 1) for j in (-1, 1)]
        marks = np.vstack([self._targets(), self._start_position()[None]])
        back = self._view_axes()[0]
        labels = marks * [1.0, 1.0, 0.0] + 0.1 * back * [1.0, 1.0, 0.0] / np.linalg.norm(back[:2])
        boxes = []
        for obj in sc.objects.values():
            low, size = np.asarray(obj.position, dtype=float), np.asarray(obj.size, dtype=float)
            for i in (-0.5, 0.5):
                for j in (-0.5, 0.5):
                    for k in (0.0, 1.0):
                        boxes.append([low[0] + i * size[0], low[1] + j * size[1], max(low[2] + k * size[2], sc.table_top)])
        links = self.arm.tool_frames(self.start_q)[0][:, None, :] + np.array([[-1, -1, 0], [1, 1, 0], [-1, 1, 0],
                                                                               [1, -1, 0]]) * 0.08  # their girth
        return np.vstack([corners, marks, marks + [0.0, 0.0, 0.03], labels, boxes, links.reshape(-1, 3)])

    def _aim(self, client) -> None:
        """Point one tab's camera at the default view for its own width and height, and bound its zoom."""
        try:
            width, height = client.camera.image_width, client.camera.image_height
        except AssertionError:  # no camera message from the tab yet
            width = height = 0
        position, look_at = self.default_camera(width / height if width and height else CAMERA_ASPECT)
        distance = float(np.linalg.norm(position - look_at))
        camera = client.camera
        camera.fov = CAMERA_FOV
        camera.up_direction = (0.0, 0.0, 1.0)
        camera.max_orbit_distance = 2.5 * distance  # never so far out that the scene is a speck
        camera.min_orbit_distance = 0.15
        camera.position = tuple(position)
        camera.look_at = tuple(look_at)

    def reset_camera(self, participant: int) -> None:
        """Put every tab of the participant back to the study's default camera (the page's "Reset view")."""
        session = self.session(participant)
        with session.lock:
            clients = [client for client, _, _ in session.clients.values()]
        for client in clients:
            self._aim(client)
