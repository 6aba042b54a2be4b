"""The built-in simulated scene: a top-down camera over a table, a block with an ArUco marker on
its top face, and a human hand that grips the block and turns it about the vertical axis.

Everything that makes one session look different from another (table texture, lighting, block
colour, marker dictionary, id, size and glue angle, skin and sleeve, the side the arm comes
from) is drawn from the session's seed, so a model trained on many sessions does not learn one
look, and one seed always renders the same pixels.

Angle convention: theta is the block's yaw, counter-clockwise seen from above (the IMU's
convention). The camera looks straight down, so a counter-clockwise turn is counter-clockwise on
screen; image rows grow downwards, so an angle measured in pixel coordinates has the opposite
sign (the "mirror" that tracking estimates against the IMU).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

DICTIONARIES = {"DICT_4X4_50": cv2.aruco.DICT_4X4_50, "DICT_5X5_50": cv2.aruco.DICT_5X5_50}
SKIN = [(195, 215, 240), (160, 185, 225), (120, 150, 200), (90, 120, 170), (60, 85, 130), (45, 65, 100)]  # BGR


def _rot(deg: float) -> np.ndarray:
    """2x2 matrix turning a vector counter-clockwise on screen by `deg` (y grows downwards)."""
    r = np.deg2rad(deg)
    return np.array([[np.cos(r), np.sin(r)], [-np.sin(r), np.cos(r)]])


def _table(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """A table texture (H, W, 3) uint8: wood grain, mottled laminate, woven cloth or plain."""
    kind = rng.choice(["wood", "mottled", "cloth", "plain"])
    base = rng.uniform(60, 200, 3)
    tint = rng.uniform(0.6, 1.0, 3)
    small = (max(8, w // 4), max(8, h // 4))
    if kind == "wood":
        yy, xx = np.mgrid[0 : small[1], 0 : small[0]].astype(np.float32)
        ang = rng.uniform(0, np.pi)
        warp = cv2.GaussianBlur(rng.normal(0, 1, (small[1], small[0])).astype(np.float32), (0, 0), 12) * 40
        s = np.sin((xx * np.cos(ang) + yy * np.sin(ang)) * rng.uniform(0.08, 0.25) + warp)
        v = 0.75 + 0.25 * s
    elif kind == "mottled":
        v = 0.8 + 0.25 * cv2.GaussianBlur(rng.normal(0, 1, (small[1], small[0])).astype(np.float32), (0, 0), rng.uniform(3, 10)) * 4
    elif kind == "cloth":
        yy, xx = np.mgrid[0 : small[1], 0 : small[0]]
        p = int(rng.integers(2, 5))
        v = 0.85 + 0.1 * (((xx // p) + (yy // p)) % 2)
    else:
        v = np.ones((small[1], small[0]), np.float32)
    v = cv2.resize(np.clip(v, 0.3, 1.3).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    img = v[..., None] * (base * tint)[None, None, :]
    img += rng.normal(0, 3.0, (h, w, 1))  # fine grain
    return np.clip(img, 0, 255).astype(np.uint8)


@dataclass
class Scene:
    width: int
    height: int
    scale: float  # pixels per pixel of the 720 x 720 reference
    dictionary: str
    marker_id: int
    marker_px: int
    marker_offset_deg: float  # the marker's glue angle on the block face
    block_px: int
    block_bgr: tuple
    skin_bgr: tuple
    sleeve_bgr: tuple
    arm_from_deg: float  # direction (on screen) from the block to the edge the arm comes from
    light_gain: float
    table_kind: str
    noise_sigma: float
    # pre-rendered assets
    _table: np.ndarray = None
    _light: np.ndarray = None  # (H, W, 3) float32 lighting map
    _sprite: np.ndarray = None  # (S, S, 4) uint8 BGRA, the block face with its marker
    _shadow: np.ndarray = None  # (S, S) float32 soft shadow alpha
    _noise: list = None

    @staticmethod
    def draw(rng: np.random.Generator, width: int = 720, height: int = 720) -> "Scene":
        scale = min(width, height) / 720.0
        dictionary = str(rng.choice(list(DICTIONARIES), p=[0.7, 0.3]))
        block_px = int(round(rng.uniform(190, 250) * scale))
        offset = float(rng.choice([-1, 1]) * rng.uniform(3, 15))
        # the rotated marker (with its white quiet zone) must stay inside the block face
        fit = block_px * 0.92 / (abs(np.cos(np.deg2rad(offset))) + abs(np.sin(np.deg2rad(offset))))
        marker_px = int(min(fit, block_px * rng.uniform(0.5, 0.72)))
        s = Scene(
            width=width,
            height=height,
            scale=scale,
            dictionary=dictionary,
            marker_id=int(rng.integers(0, 50)),
            marker_px=marker_px,
            marker_offset_deg=offset,
            block_px=block_px,
            block_bgr=tuple(int(c) for c in rng.uniform(30, 230, 3)),
            skin_bgr=tuple(int(c) for c in np.array(SKIN[int(rng.integers(len(SKIN)))]) + rng.uniform(-12, 12, 3)),
            sleeve_bgr=tuple(int(c) for c in rng.uniform(20, 220, 3)),
            arm_from_deg=float(rng.choice([-90, 0, 90, 180]) + rng.uniform(-25, 25)),
            light_gain=float(rng.uniform(0.75, 1.15)),
            table_kind="",
            noise_sigma=float(rng.uniform(1.0, 3.0)),
        )
        s._build(rng)
        return s

    def _build(self, rng: np.random.Generator) -> None:
        w, h = self.width, self.height
        self._table = _table(rng, w, h)
        # lighting: gain, colour temperature, a linear gradient and a vignette
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        g = rng.normal(0, 1, 2)
        g = g / (np.linalg.norm(g) + 1e-9) * rng.uniform(0.0, 0.35)
        grad = 1 + g[0] * (xx / w - 0.5) + g[1] * (yy / h - 0.5)
        r2 = ((xx / w - 0.5) ** 2 + (yy / h - 0.5) ** 2) / 0.5
        vig = 1 - rng.uniform(0.0, 0.35) * r2
        temp = rng.uniform(0.88, 1.12, 3).astype(np.float32)
        self._light = (self.light_gain * grad * vig)[..., None] * temp[None, None, :]
        # the block face: a bevelled square with the marker glued on at marker_offset_deg
        S = int(np.ceil(self.block_px * np.sqrt(2))) + 8
        sprite = np.zeros((S, S, 4), np.uint8)
        c = S / 2
        half = self.block_px / 2
        face = np.array([[c - half, c - half], [c + half, c - half], [c + half, c + half], [c - half, c + half]], np.int32)
        cv2.fillConvexPoly(sprite, face, (*self.block_bgr, 255), cv2.LINE_AA)
        bevel = max(2, int(5 * self.scale))
        cv2.polylines(sprite, [face], True, (*[int(v * 0.65) for v in self.block_bgr], 255), bevel, cv2.LINE_AA)
        dic = cv2.aruco.getPredefinedDictionary(DICTIONARIES[self.dictionary])
        bits = dic.markerSize + 2
        inner = int(round(self.marker_px * bits / (bits + 2)))  # marker body; one module of white on each side
        marker = cv2.aruco.generateImageMarker(dic, self.marker_id, inner)
        quiet = cv2.copyMakeBorder(marker, *([(self.marker_px - inner) // 2] * 4), cv2.BORDER_CONSTANT, value=255)
        m = cv2.cvtColor(quiet, cv2.COLOR_GRAY2BGR)
        mh = m.shape[0]
        M = cv2.getRotationMatrix2D((mh / 2, mh / 2), self.marker_offset_deg, 1.0)
        M[:, 2] += c - mh / 2
        warped = cv2.warpAffine(m, M, (S, S), flags=cv2.INTER_LINEAR, borderValue=(0, 0, 0))
        mask = cv2.warpAffine(np.full((mh, mh), 255, np.uint8), M, (S, S), flags=cv2.INTER_LINEAR)
        a = mask.astype(np.float32)[..., None] / 255.0
        sprite[..., :3] = (warped * a + sprite[..., :3] * (1 - a)).astype(np.uint8)
        self._sprite = sprite
        self._shadow = cv2.GaussianBlur(sprite[..., 3].astype(np.float32) / 255.0, (0, 0), 6 * self.scale) * 0.45
        self._noise = [rng.normal(0, self.noise_sigma, (h, w, 3)).astype(np.float32) for _ in range(6)]

    # --- per frame ----------------------------------------------------------------------------
    def _paste(self, img: np.ndarray, theta_deg: float, center: np.ndarray, lift: float = 1.0) -> None:
        """Composite the block (and its shadow) turned by theta onto img, in place; lift > 1:
        the block raised off the table, seen larger, its shadow cast further off."""
        S = self._sprite.shape[0]
        x0, y0 = int(center[0] - S / 2), int(center[1] - S / 2)
        M = cv2.getRotationMatrix2D((S / 2, S / 2), theta_deg, lift)
        M[:, 2] += (center[0] - S / 2 - x0, center[1] - S / 2 - y0)
        # ROI clipped to the image
        ax0, ay0, ax1, ay1 = max(x0, 0), max(y0, 0), min(x0 + S, self.width), min(y0 + S, self.height)
        if ax1 <= ax0 or ay1 <= ay0:
            return
        roi = img[ay0:ay1, ax0:ax1].astype(np.float32)
        Mr = M.copy()
        Mr[:, 2] -= (ax0 - x0, ay0 - y0)
        size = (ax1 - ax0, ay1 - ay0)
        sh = 8 * self.scale * (1 + 20 * (lift - 1))
        Ms = Mr.copy()
        Ms[:, 2] += (sh * 0.7, sh)
        shadow = cv2.warpAffine(self._shadow, Ms, size, flags=cv2.INTER_LINEAR)
        roi *= 1 - shadow[..., None]
        spr = cv2.warpAffine(self._sprite, Mr, size, flags=cv2.INTER_LINEAR)
        a = spr[..., 3:4].astype(np.float32) / 255.0
        roi = roi * (1 - a) + spr[..., :3].astype(np.float32) * a
        img[ay0:ay1, ax0:ax1] = roi.astype(np.uint8)

    def _hand(self, img: np.ndarray, theta_deg: float, center: np.ndarray, lift: float = 1.0) -> None:
        """Draw the forearm, palm, thumb and fingers gripping the block's sides, in place.

        Hand coordinates (u, v) in units of the block's half side h: u points from the block
        centre towards the arm, v across it. The hand turns with the block; the forearm runs
        from the turning wrist to a fixed point on the frame edge, so it bends as a real one does.
        """
        h = self.block_px / 2 * lift
        arm = self.arm_from_deg
        R = _rot(arm + theta_deg)

        def P(u, v):
            return center + R @ np.array([u * h, v * h])

        skin = np.array(self.skin_bgr, float)
        dark = tuple(int(c) for c in skin * 0.7)
        lite = tuple(int(c) for c in np.clip(skin, 0, 255))
        lw = max(1, int(2 * self.scale))
        # forearm, to the frame edge the arm comes from
        d = _rot(self.arm_from_deg) @ np.array([1.0, 0.0])
        far = center + d * 2.0 * max(self.width, self.height)
        nrm = np.array([-d[1], d[0]])
        wrist_a, wrist_b = P(2.25, -0.55), P(2.25, 0.55)
        mid = center + d * (2.9 * h)
        poly = np.array([wrist_a, wrist_b, mid + nrm * 0.62 * h, far + nrm * 0.7 * h, far - nrm * 0.7 * h, mid - nrm * 0.62 * h])
        cv2.fillPoly(img, [poly.astype(np.int32)], lite, cv2.LINE_AA)
        sleeve0 = center + d * (3.6 * h)
        sleeve = np.array([sleeve0 + nrm * 0.8 * h, far + nrm * 0.85 * h, far - nrm * 0.85 * h, sleeve0 - nrm * 0.8 * h])
        cv2.fillPoly(img, [sleeve.astype(np.int32)], self.sleeve_bgr, cv2.LINE_AA)
        # palm, just off the block's edge (clear of the face: a hand over the marker's white
        # border is an occlusion, which a clean session must not have)
        pc = P(1.72, 0.0)
        axes = (int(0.62 * h), int(0.78 * h))
        ang = -(arm + theta_deg)
        cv2.ellipse(img, (int(pc[0]), int(pc[1])), axes, ang, 0, 360, lite, -1, cv2.LINE_AA)
        cv2.ellipse(img, (int(pc[0]), int(pc[1])), axes, ang, 0, 360, dark, lw, cv2.LINE_AA)

        def finger(pts, width):
            pts = [P(*p) for p in pts]
            for a, b in zip(pts, pts[1:]):
                cv2.line(img, tuple(a.astype(int)), tuple(b.astype(int)), dark, int(width * h) + 2 * lw, cv2.LINE_AA)
            for a, b in zip(pts, pts[1:]):
                cv2.line(img, tuple(a.astype(int)), tuple(b.astype(int)), lite, int(width * h), cv2.LINE_AA)

        finger([(1.35, 0.62), (0.75, 1.08), (0.15, 1.07)], 0.24)  # thumb along the +v side
        finger([(1.3, -0.55), (0.7, -1.1), (-0.25, -1.08)], 0.2)  # index along the -v side
        finger([(1.4, -0.3), (0.95, -1.2), (0.2, -1.2)], 0.2)  # middle, below it
        finger([(1.65, -0.6), (1.3, -1.05), (1.0, -1.15)], 0.18)  # ring, curled
        finger([(1.9, -0.55), (1.7, -0.9)], 0.16)  # little, curled

    def compose(self, theta_deg: float, center_offset=(0.0, 0.0), lift: float = 1.0) -> np.ndarray:
        """The scene before lighting: table, block turned by theta (deg), hand; lift: the
        block's apparent scale (1 on the table). (H, W, 3) uint8."""
        img = self._table.copy()
        center = np.array([self.width / 2 + center_offset[0], self.height / 2 + center_offset[1]])
        self._paste(img, theta_deg, center, lift)
        self._hand(img, theta_deg, center, lift)
        return img

    def light(self, img: np.ndarray, flicker: float = 1.0, noise: int | None = None) -> np.ndarray:
        out = img.astype(np.float32) * self._light
        if flicker != 1.0:
            out *= flicker
        if noise is not None:
            out += self._noise[noise % len(self._noise)]
        return np.clip(out, 0, 255).astype(np.uint8)

    def render(self, theta_deg: float, center_offset=(0.0, 0.0), flicker: float = 1.0, noise: int | None = None, lift: float = 1.0) -> np.ndarray:
        """One camera frame (H, W, 3) BGR uint8 with the block at yaw theta_deg."""
        return self.light(self.compose(theta_deg, center_offset, lift), flicker, noise)

    def background(self) -> np.ndarray:
        """The empty, lit table: the plate the out-of-frame anomaly composites onto."""
        return self.light(self._table)

    def describe(self) -> dict:
        return {
            "scene.dictionary": self.dictionary,
            "scene.marker_id": self.marker_id,
            "scene.marker_px": self.marker_px,
            "scene.marker_offset_deg": round(self.marker_offset_deg, 3),
            "scene.block_px": self.block_px,
            "scene.arm_from_deg": round(self.arm_from_deg, 2),
            "scene.light_gain": round(self.light_gain, 3),
            "scene.noise_sigma": round(self.noise_sigma, 3),
        }
