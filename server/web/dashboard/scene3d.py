"""The 3D view: the pendulum's link and mass at the live angle, the two muscles between their
base points and the lever, coloured by pressure (blue = empty, red = 3 bar gauge).

Layout as in ppam_core.joint (eqs 2.6-2.7): pivot at the origin, muscle i's base point B_i at
(∓b, -l_b) and its lever point D_i at distance d from the pivot, at ±alpha from the upward
vertical, turning with the link. Drawn in viser's x-z plane (z up); the link hangs along -z.
"""

from __future__ import annotations

import math

import numpy as np
import viser

from ppam_core.config import ExperimentConfig
from ppam_core.joint import attachment_points_m
from ppam_core.params import joint_params

P_FULL_BAR = 3.0  # gauge pressure drawn fully red


def pressure_rgb(p_bar: float) -> tuple[int, int, int]:
    x = min(max(p_bar / P_FULL_BAR, 0.0), 1.0)
    return int(40 + 215 * x), int(90 * (1 - x) + 40), int(230 * (1 - x) + 25)


def _rotation_wxyz(theta_rad: float) -> tuple[float, float, float, float]:
    # a turn about -y maps +x towards +z, i.e. counter-clockwise in the x-z plane seen from -y
    return (math.cos(theta_rad / 2), 0.0, -math.sin(theta_rad / 2), 0.0)


# (deg, bar, bar): the smallest change the scene shows, a few counts of the 4096-count encoder
# and of the 12-bit pressure inputs; a moving pendulum crosses it at every refresh.
SCENE_DEADBAND = (0.2, 0.02, 0.02)


CAMERA_SHIFT_M = 0.8

class PendulumScene:
    def __init__(self, server: viser.ViserServer, cfg: ExperimentConfig):
        self.server = server
        self._shown: tuple[float, float, float] | None = None
        scene = server.scene
        scene.set_up_direction("+z")
        p, j = cfg.model.pendulum, cfg.model.joint
        self.b_m, self.lb_m, self.d_m = j.b_mm * 1e-3, j.lb_mm * 1e-3, j.d_mm * 1e-3
        self.alpha_rad = math.radians(j.alpha_deg)
        self.joint = joint_params(cfg)
        scene.add_box("/base", dimensions=(2.4 * self.b_m + 0.05, 0.06, 0.02), color=(90, 90, 90),
                      position=(0.0, 0.0, -self.lb_m - 0.01))
        scene.add_icosphere("/pivot", radius=0.012, color=(30, 30, 30))
        self.link = scene.add_frame("/link", show_axes=False, wxyz=_rotation_wxyz(0.0))
        scene.add_box("/link/bar", dimensions=(0.02, 0.02, p.l2_m), color=(160, 160, 170),
                      position=(0.0, 0.0, -p.l2_m / 2))
        scene.add_box("/link/lever", dimensions=(2 * self.d_m * math.sin(self.alpha_rad) + 0.01, 0.015, 0.01),
                      color=(120, 120, 130), position=(0.0, 0.0, self.d_m * math.cos(self.alpha_rad)))
        scene.add_icosphere("/link/mass", radius=0.05, color=(200, 160, 40), position=(0.0, 0.0, -p.l1_m))
        self.muscles = scene.add_line_segments(
            "/muscles", points=self._muscle_points(0.0), colors=np.array([[[0, 0, 255]] * 2, [[0, 0, 255]] * 2],
                                                                           dtype=np.uint8), thickness=0.012)
        self.angle_label = scene.add_label("/label", "0.0 deg", position=(0.0, 0.0, 0.12))
        scene.configure_environment_map(None)  # no HDRI download: the lab may be offline
        # Shadow maps redraw the scene once more per light for every frame: in a browser that draws
        # WebGL on the CPU (SwiftShader, a lab PC without a GPU) a run's dashboard cost Chromium
        # ~15 % less with them off (measured), and a schematic pendulum needs no shadows.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        # looking CAMERA_SHIFT_M to the pendulum's right: it and its label sit in the middle of the
        # page's part the panel (half the width, on the right) leaves free
        server.initial_camera.position = (0.35 + CAMERA_SHIFT_M, -1.1, 0.05)
        server.initial_camera.look_at = (CAMERA_SHIFT_M, 0.0, -0.18)
        server.initial_camera.up = (0.0, 0.0, 1.0)

    def _muscle_points(self, theta_rad: float) -> np.ndarray:
        b1, d1, b2, d2 = attachment_points_m(theta_rad, self.joint)
        return np.array([[[x, 0.0, y] for x, y in (b1, d1)], [[x, 0.0, y] for x, y in (b2, d2)]], dtype=np.float32)

    def update(self, theta_deg: float, p1_bar: float, p2_bar: float) -> None:
        """Sends the scene only when it moves by more than the sensors' noise (SCENE_DEADBAND):
        every update is redrawn by every browser, in software in a headless one, and the noise of a
        resting rig changed the label's last digit in every other update."""
        now = (theta_deg, p1_bar, p2_bar)
        if self._shown is not None and all(
                abs(v - w) < band for v, w, band in zip(now, self._shown, SCENE_DEADBAND, strict=True)):
            return
        self._shown = now
        shown = f"{theta_deg:+.1f} deg  p1 {p1_bar:.2f}  p2 {p2_bar:.2f} bar gauge"
        th = math.radians(theta_deg)
        c1, c2 = pressure_rgb(p1_bar), pressure_rgb(p2_bar)
        with self.server.atomic():
            self.link.wxyz = _rotation_wxyz(th)
            self.muscles.points = self._muscle_points(th)
            self.muscles.colors = np.array([[c1, c1], [c2, c2]], dtype=np.uint8)
            self.angle_label.text = shown
