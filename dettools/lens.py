"""The camera's lens model: a camera tilted over the table and a radial distortion, mapping the
ideal top-down view of the table to the pixels the camera records. Below every stage: the
sim's realistic camera (record/camera.py) applies it to render a session, and the tracker
inverts it to read the marker's yaw as seen from above (vision.yaw), where the log says which
lens took it (the session's camera.tilt_deg, camera.k1 and camera.f_px; docs/log-format.md).

Model, for a frame of w x h pixels, centre c = ((w - 1) / 2, (h - 1) / 2):
- zoom: the top-down view scaled about c by 1 / zoom (zoom <= 1: just enough that every
  pixel the camera records falls inside the view, no border a real lens would not show);
- tilt: the view turned by tilt_deg about the image's x axis, K R K^-1 with K the pinhole of
  focal f_px, shifted so c stays on the table's centre (the camera aimed at the same spot);
- distortion: x_d = x_u (1 + k1 |x_u|^2), radii normalised by the half-diagonal (barrel for
  k1 < 0).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np


@dataclass(frozen=True)
class Lens:
    tilt_deg: float  # camera tilt about the image x axis
    k1: float  # radial distortion at the half-diagonal
    f_px: float  # focal length, pixels
    width: int
    height: int

    @classmethod
    def of_session(cls, session: dict) -> Lens | None:
        """The lens a log's session record describes (its values are strings, as MCAP metadata
        stores them), or None where it names none: a camera with no lens model is read as
        it records (the ideal camera, an imported video)."""
        keys = ("camera.tilt_deg", "camera.k1", "camera.f_px", "width", "height")
        if not all(k in session for k in keys):
            return None
        try:
            t, k1, f = (float(session[k]) for k in keys[:3])
            return cls(t, k1, f, int(session["width"]), int(session["height"]))
        except ValueError:
            return None

    def describe(self) -> dict:
        """The lens as a pass's parameters record it (a later pass rebuilds it with of_session)."""
        return {"camera.tilt_deg": self.tilt_deg, "camera.k1": self.k1, "camera.f_px": self.f_px, "width": self.width, "height": self.height}

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.width - 1) / 2, (self.height - 1) / 2])

    @property
    def half(self) -> float:
        """The half-diagonal, the distortion's unit radius."""
        return float(np.hypot(*self.centre))

    @cached_property
    def homography(self) -> np.ndarray:
        """(3, 3): a pixel of the top-down view (before the zoom) -> the tilted camera's
        undistorted pixel (made once per lens, as the inverse and the zoom are)."""
        cx, cy = self.centre
        K = np.array([[self.f_px, 0, cx], [0, self.f_px, cy], [0, 0, 1.0]])
        a = np.deg2rad(self.tilt_deg)
        R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        H = K @ R @ np.linalg.inv(K)
        c = H @ np.array([cx, cy, 1.0])
        return np.array([[1, 0, cx - c[0] / c[2]], [0, 1, cy - c[1] / c[2]], [0, 0, 1.0]]) @ H

    def undistort(self, pts: np.ndarray) -> np.ndarray:
        """(N, 2) recorded pixels -> undistorted, the distortion inverted by fixed-point
        iteration (it converges for |k1| <= 0.5)."""
        c, half = self.centre, self.half
        d = (pts - c) / half
        u = d.copy()
        for _ in range(10):
            u = d / (1 + self.k1 * (u * u).sum(axis=1, keepdims=True))
        return u * half + c

    def unzoomed(self, pts: np.ndarray) -> np.ndarray:
        """(N, 2) recorded pixels -> the top-down view before the zoom."""
        p = np.c_[self.undistort(pts), np.ones(len(pts))] @ self._inverse.T
        return p[:, :2] / p[:, 2:]

    @cached_property
    def _inverse(self) -> np.ndarray:
        return np.linalg.inv(self.homography)

    @cached_property
    def zoom(self) -> float:
        """The scale (<= 1) about the centre that brings the whole frame's footprint in the
        top-down view inside it: the frame's border pixels, undistorted and un-tilted."""
        w, h = self.width, self.height
        t = np.linspace(0, 1, 64)
        border = np.r_[np.c_[t * (w - 1), 0 * t], np.c_[t * (w - 1), 0 * t + h - 1], np.c_[0 * t, t * (h - 1)], np.c_[0 * t + w - 1, t * (h - 1)]]
        c = self.centre
        reach = np.max(np.abs(self.unzoomed(border) - c) / c, axis=0).max()
        return float(min(1.0, 1.0 / reach))

    def to_view(self, pts: np.ndarray) -> np.ndarray:
        """(N, 2) recorded pixels -> pixels of the top-down view the camera was rendered from
        (the inverse of to_camera)."""
        c = self.centre
        return c + self.zoom * (self.unzoomed(pts) - c)

    def to_camera(self, pts: np.ndarray) -> np.ndarray:
        """(N, 2) pixels of the top-down view -> where the camera records them: the zoom, the
        tilt's homography, then the distortion."""
        c, half = self.centre, self.half
        q = c + (pts - c) / self.zoom
        q = np.c_[q, np.ones(len(q))] @ self.homography.T
        x = (q[:, :2] / q[:, 2:] - c) / half
        return x * (1 + self.k1 * (x * x).sum(axis=1, keepdims=True)) * half + c

    @cached_property
    def view_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(map_x, map_y) (H, W) float32 for cv2.remap of a recorded frame into the top-down
        view: for each pixel of the view, where the camera recorded it (to_camera)."""
        yy, xx = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        p = self.to_camera(np.c_[xx.ravel(), yy.ravel()])
        return tuple(p[:, k].reshape(self.height, self.width).astype(np.float32) for k in (0, 1))

    @cached_property
    def footprint(self) -> np.ndarray:
        """(H, W) bool: the pixels of the top-down view the camera records (inside the frame)."""
        mx, my = self.view_maps
        return (mx >= 0) & (mx <= self.width - 1) & (my >= 0) & (my <= self.height - 1)

    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(map_x, map_y) (H, W) float32 for cv2.remap: for each recorded pixel, where it falls
        in the top-down view (to_view). Made once per lens (_maps: a lens is its values, so the
        lens of every Alignment of one log is one key), read-only."""
        return _maps(self)


@lru_cache(maxsize=4)
def _maps(lens: Lens) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = np.mgrid[0 : lens.height, 0 : lens.width].astype(np.float64)
    p = lens.to_view(np.c_[xx.ravel(), yy.ravel()])
    out = tuple(p[:, k].reshape(lens.height, lens.width).astype(np.float32) for k in (0, 1))
    for m in out:
        m.flags.writeable = False  # shared by every caller of this lens
    return out
