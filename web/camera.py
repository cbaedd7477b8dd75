"""The camera of the view: it frames the swarm as it is now (its extent plus a margin,
not the whole path) and, while "Follow swarm" is on, follows the centroid of the alive
drones at ``chart_hz``: each connected client's camera is translated so that it looks at
the (smoothed) centroid, keeping that client's viewing direction and distance. viser
reports a user's drag and the echo of our own update alike, so a user who wants to pan
away turns following off.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from web.model import Frame

__all__ = ["VIEW_DIRECTION", "CameraMixin"]

VIEW_DIRECTION = np.array([-0.5, -0.75, 0.5]) / np.linalg.norm([-0.5, -0.75, 0.5])
"""From the look-at point towards the camera, at first (above, behind and to the left)."""


class CameraMixin:
    """The camera part of :class:`web.view.SwarmView`. It uses the view's ``server``,
    ``cfg``, ``layers``, ``ground``, ``cb_follow``, ``_lock`` and ``current_time()``, and
    keeps ``camera_target``, ``camera_radius``, ``camera_set`` and ``_reframe``."""

    camera_target: np.ndarray | None
    camera_radius: float
    camera_set: bool
    _reframe: bool
    server: Any
    cfg: Any
    layers: list[Any]
    ground: Any
    cb_follow: Any
    _lock: Any

    def current_time(self) -> float | None:
        raise NotImplementedError

    def _swarm_extent(self, frames: Sequence[Frame]) -> tuple[np.ndarray, float] | None:
        """The centroid (3,) of the alive drones of every layer, in the world [m], and
        the largest distance of one from it [m]; None if no drone has a position."""
        pts = [f.alive_positions + layer.offset for layer, f in zip(self.layers, frames,
                                                                    strict=True)]
        allp = np.concatenate(pts) if pts else np.zeros((0, 3))
        if not len(allp):
            return None
        centre = allp.mean(axis=0)
        return centre, float(np.linalg.norm(allp - centre, axis=1).max())

    def view_distance(self, radius: float, fov: float = math.radians(75.0)) -> float:
        """How far from the centroid the camera frames a swarm of ``radius`` [m] (the
        drawings' size included) with its margin (:attr:`ViewConfig.view_margin`), for a
        vertical field of view ``fov`` [rad]."""
        drawn = 2.0 * (radius + self.cfg.drone_size)
        span = max(drawn * self.cfg.view_margin, self.cfg.min_view_span)
        return 0.5 * span / math.tan(0.5 * fov)

    def _set_camera(self) -> None:
        """The camera new clients start with: on the swarm as it is now."""
        t = self.current_time()
        frames = [layer.source.frame(t) for layer in self.layers]
        box = None if any(f is None for f in frames) else self._swarm_extent(frames)
        if box is None:
            self.server.initial_camera.position = (-8.0, -8.0, 6.0)
            self.server.initial_camera.look_at = (0.0, 0.0, 1.0)
            return
        centre, radius = box
        self.camera_target, self.camera_radius = centre, radius
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(
            centre + VIEW_DIRECTION * self.view_distance(radius))
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self._move_ground(centre)
        self.camera_set = True

    def _move_ground(self, centre: np.ndarray) -> None:
        # in whole sections, so the grid lines do not seem to slide under the swarm
        sec = 5.0
        pos = (round(float(centre[0]) / sec) * sec, round(float(centre[1]) / sec) * sec, 0.0)
        if tuple(self.ground.position) != pos:
            self.ground.position = pos

    def _aim(self, client: Any, reframe: bool = False,
             direction: np.ndarray | None = None) -> None:
        """Translate one client's camera onto :attr:`camera_target`, keeping its viewing
        direction (unless ``direction``, towards the camera, is given) and its distance
        (``reframe``: the distance that frames the swarm)."""
        cam = client.camera
        try:
            look, pos, fov = np.array(cam.look_at), np.array(cam.position), float(cam.fov)
        except AssertionError:  # no camera message from this client yet
            return
        target = self.camera_target
        back = pos - look
        if not reframe and float(np.linalg.norm(target - look)) < 1e-3:
            return
        if reframe:
            norm = float(np.linalg.norm(back))
            if direction is None:
                direction = back / norm if norm > 1e-6 else VIEW_DIRECTION
            back = direction * self.view_distance(self.camera_radius,
                                                  fov if fov > 0 else math.radians(75.0))
        with client.atomic():
            cam.position = target + back  # (viser moves the look-at along with it)
            cam.look_at = target

    def _follow(self, frames: Sequence[Frame]) -> None:
        """Move the camera target towards the swarm's centroid and every connected
        client's camera with it (at ``chart_hz``, while "Follow swarm" is on)."""
        box = self._swarm_extent(frames)
        if box is None:
            return
        centre, radius = box
        self.camera_radius = radius
        far = max(4.0 * radius, self.cfg.min_view_span)
        if self.camera_target is None or np.linalg.norm(centre - self.camera_target) > far:
            self.camera_target = centre  # a seek or a jump: no slow glide across the scene
        else:  # a first-order lag: smooth at chart_hz, one time constant behind
            gain = 1.0 - math.exp(-1.0 / (self.cfg.chart_hz * self.cfg.follow_tau_s))
            self.camera_target = self.camera_target + gain * (centre - self.camera_target)
        self._move_ground(self.camera_target)
        if not self.cb_follow.value:
            return
        reframe, self._reframe = self._reframe, False
        for client in self.server.get_clients().values():
            self._aim(client, reframe)

    def _on_client_connect(self, client: Any) -> None:
        """Start a new client on the swarm as it is now, framed from the default side
        (its first camera report is viser's default pose, no choice of the user's)."""
        with self._lock:
            if self.camera_target is not None:
                self._aim(client, reframe=True, direction=VIEW_DIRECTION)
