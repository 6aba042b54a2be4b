"""The sim's camera: what a real USB or network camera does to the scene between the light
leaving the table and the JPEG leaving the device (`det record --source sim --camera`).

"ideal" is the look every earlier log has: the scene rendered at the frame's instant, six
pre-drawn noise fields in turn, JPEG at the session's quality. "realistic" turns on every
effect below; `effects` picks any subset, so each one's cost to detection and tracking can be
measured alone. Each effect's parameters go into the session metadata (describe()).

- blur: the shutter is open exposure_s; the frame is the mean of sub-frames rendered over that
  time, so the block's turn and the hand's sway smear as they do on a sensor.
- rolling-shutter: row r starts its exposure r/H * readout_s after row 0, so a fast turn skews.
  With blur, each row averages the sub-frames inside its own window.
- exposure: auto-exposure and auto white balance, each a first-order lag (ae_tau_s, wb_tau_s)
  towards a mean of AE_TARGET grey and a grey-world balance at 0.3 strength; a change of the room's light shows
  first, then fades as the camera catches up (converged at frame 0: the camera has been running).
- lens: the camera tilted by tilt_deg about the image's x axis and aimed at the same spot (the
  table plane is seen in perspective: a homography of the top-down view), radial distortion k1
  (barrel for k1 < 0), focal f_px, zoomed in just enough that no pixel falls outside the view
  (dettools/lens.py, which the tracker inverts); one remap per frame, precomputed.
- noise: shot noise (variance gain_dn * signal, in 8-bit numbers) and read noise (read_dn),
  a fresh draw every frame, as a live sensor's (the ideal camera cycles six fixed fields).
- compression: JPEG at jpeg_quality (a USB/network camera's 70) instead of the session's.

Every draw comes from the camera's own Generator (seeded from the session seed, apart from the
scene's), so one seed gives the same session, with the same motion, under either camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dettools.errors import check
from dettools.lens import Lens

EFFECTS = ("blur", "rolling-shutter", "exposure", "lens", "noise", "compression")
MODELS = ("ideal", "realistic")
AE_TARGET = 110.0  # the 8-bit mean auto-exposure holds the frame at


@dataclass(frozen=True)
class CameraConfig:
    effects: tuple[str, ...] = ()  # () is the ideal camera; EFFECTS all is the realistic one
    exposure_s: float = 1 / 60  # shutter open time (blur)
    readout_s: float = 1 / 45  # row 0 to the last row (rolling shutter)
    subframes: int = 8  # renders over the exposure and readout window
    ae_tau_s: float = 0.6  # auto-exposure lag
    wb_tau_s: float = 1.2  # white-balance lag
    tilt_deg: float = 6.0  # camera tilt about the image x axis (lens)
    k1: float = -0.05  # radial distortion at the frame's half-diagonal, normalised by f_px (lens)
    f_px: float | None = None  # focal length in pixels; None: 0.9 x the frame width
    gain_dn: float = 0.12  # shot-noise variance per 8-bit level (noise)
    read_dn: float = 1.5  # read noise, 1 sigma, 8-bit levels (noise)
    jpeg_quality: int = 70  # compression

    def __post_init__(self):
        bad = [e for e in self.effects if e not in EFFECTS]
        check(not bad, "camera effects", f"some of {', '.join(EFFECTS)}", ",".join(bad))
        check(0 < self.exposure_s <= 0.1, "exposure_s", "in (0, 0.1] s", self.exposure_s)
        check(0 < self.readout_s <= 0.1, "readout_s", "in (0, 0.1] s", self.readout_s)
        check(2 <= self.subframes <= 64, "subframes", "in [2, 64]", self.subframes)
        check(self.ae_tau_s > 0 and self.wb_tau_s > 0, "ae_tau_s/wb_tau_s", "> 0 s", (self.ae_tau_s, self.wb_tau_s))
        check(0 <= abs(self.tilt_deg) <= 30, "tilt_deg", "in [-30, 30]", self.tilt_deg)
        check(-0.5 <= self.k1 <= 0.5, "k1", "in [-0.5, 0.5]", self.k1)
        check(self.f_px is None or self.f_px > 0, "f_px", "> 0 or None", self.f_px)
        check(self.gain_dn >= 0 and self.read_dn >= 0, "gain_dn/read_dn", ">= 0", (self.gain_dn, self.read_dn))
        check(1 <= self.jpeg_quality <= 100, "camera jpeg_quality", "in [1, 100]", self.jpeg_quality)

    @classmethod
    def of(cls, model: str, effects: tuple[str, ...] | None = None) -> CameraConfig:
        """The named model's camera, or the effects given (which override it)."""
        check(model in MODELS, "camera", f"one of {', '.join(MODELS)}", model)
        return cls(effects=tuple(effects) if effects is not None else (EFFECTS if model == "realistic" else ()))

    @property
    def ideal(self) -> bool:
        return not self.effects

    def has(self, effect: str) -> bool:
        return effect in self.effects

    def describe(self, width: int) -> dict:
        """Session metadata: camera.* for the effects on (their parameters), "ideal" without."""
        d = {"camera": "ideal" if self.ideal else ("realistic" if set(self.effects) == set(EFFECTS) else "custom"),
             "camera.effects": ",".join(self.effects)}
        keys = {"blur": ("exposure_s",), "rolling-shutter": ("readout_s",), "exposure": ("ae_tau_s", "wb_tau_s"),
                "lens": ("tilt_deg", "k1"), "noise": ("gain_dn", "read_dn"), "compression": ("jpeg_quality",)}
        for e in self.effects:
            for k in keys[e]:
                v = getattr(self, k)
                d[f"camera.{k}"] = v if isinstance(v, int) else round(float(v), 6)
        if self.has("blur") or self.has("rolling-shutter"):
            d["camera.subframes"] = self.subframes
        if self.has("lens"):
            d["camera.f_px"] = round(self.focal(width), 3)
        return d

    def focal(self, width: int) -> float:
        return float(self.f_px) if self.f_px else 0.9 * width

    def lens(self, width: int, height: int) -> Lens:
        """The lens model (dettools/lens.py) of this camera for a frame of width x height."""
        return Lens(self.tilt_deg, self.k1, self.focal(width), width, height)


class Camera:
    """One session's camera. capture(radiance, t) -> the 8-bit frame; `radiance(t)` gives the
    scene's light at time t (s) as (H, W, 3) float32 in 8-bit units (the ideal camera's frame,
    before its noise). State (the AE and WB gains) carries from frame to frame, so frames must
    be captured in order."""

    def __init__(self, cfg: CameraConfig, width: int, height: int, fps: float, seed: int):
        self.cfg, self.w, self.h, self.fps = cfg, width, height, fps
        self.rng = np.random.default_rng([seed, 0xCA3E])  # apart from the scene's and the operator's draws
        self.gain: float | None = None  # AE gain, set from the first frame (converged)
        self.wb: np.ndarray | None = None  # (3,) white-balance gains
        self.maps = cfg.lens(width, height).maps() if cfg.has("lens") else None

    def offsets(self) -> np.ndarray:
        """(K,) sub-frame times after the frame's start (s): spread over the exposure and the
        readout windows of every row; (1,) [0] without blur or rolling shutter."""
        c = self.cfg
        span = (c.exposure_s if c.has("blur") else 0.0) + (c.readout_s if c.has("rolling-shutter") else 0.0)
        if span == 0:
            return np.zeros(1)
        K = c.subframes
        return (np.arange(K) + 0.5) / K * span

    def row_weights(self) -> np.ndarray:
        """(H, K) each row's weight on each sub-frame (rows sum to 1): the sub-frames inside the
        row's exposure window [r/H * readout, + exposure]; the nearest one where none is."""
        c, t = self.cfg, self.offsets()
        if t.size == 1:
            return np.ones((self.h, 1))
        start = (np.arange(self.h) / self.h * c.readout_s)[:, None] if c.has("rolling-shutter") else np.zeros((self.h, 1))
        length = c.exposure_s if c.has("blur") else 0.0
        wt = ((t[None] >= start) & (t[None] < start + length)).astype(float)
        empty = wt.sum(1) == 0
        if empty.any():  # a row whose window holds no sub-frame (no blur): its nearest one
            near = np.abs(t[None] - (start + length / 2)).argmin(1)
            wt[empty, near[empty]] = 1.0
        return wt / wt.sum(1, keepdims=True)

    def capture(self, radiance, t: float, light: np.ndarray | float = 1.0) -> np.ndarray:
        """The frame starting at t (s): (H, W, 3) uint8 BGR. radiance(t): the scene at time t,
        (H, W, 3) in 8-bit units (uint8 or float); light: a static map (H, W, 3) or a factor it
        is multiplied by after the exposure's sum (the sim's lighting, the same at every
        sub-frame, so it is applied once)."""
        c = self.cfg
        offs = self.offsets()
        if offs.size == 1:
            img = radiance(t).astype(np.float32)
        else:
            wt = self.row_weights().astype(np.float32)  # (H, K)
            img = np.zeros((self.h, self.w, 3), np.float32)
            for k, dt in enumerate(offs):
                rows = np.flatnonzero(wt[:, k])
                if rows.size:  # only the rows exposed at this sub-frame (a band, with a rolling shutter)
                    r0, r1 = rows[0], rows[-1] + 1
                    img[r0:r1] += radiance(t + dt)[r0:r1] * wt[r0:r1, k, None, None]
        img *= light
        if self.maps is not None:
            img = cv2.remap(img, *self.maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if c.has("exposure"):
            img = self._expose(img)
        if c.has("noise"):
            var = c.gain_dn * np.clip(img, 0, None) + c.read_dn**2
            img = img + self.rng.standard_normal(img.shape, dtype=np.float32) * np.sqrt(var)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def plate(self, background: np.ndarray) -> np.ndarray:
        """The empty table as this camera shows it at its first frame's gains, without noise:
        the out-of-frame anomaly's plate, in the same geometry and colour as the frames."""
        img = background.astype(np.float32)
        if self.maps is not None:
            img = cv2.remap(img, *self.maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if self.cfg.has("exposure") and self.gain is not None:
            img = img * self.gain * self.wb[None, None]
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def _expose(self, img: np.ndarray) -> np.ndarray:
        """AE and WB: the gains set from the frames before (first-order lags of one frame's
        step towards their targets), applied, then moved towards this frame's targets."""
        c = self.cfg
        mean = img.reshape(-1, 3).mean(0) + 1e-3  # (3,) BGR
        g_target = AE_TARGET / float(mean.mean())
        # grey world at 0.3 strength (in log), clamped: a camera's AWB corrects the light's
        # tint but is only partly fooled by a dominant colour (a red table stays red)
        wb_target = np.clip((float(mean.mean()) / mean) ** 0.3, 0.87, 1.15)
        if self.gain is None:  # converged at the first frame: the camera has been running
            self.gain, self.wb = g_target, wb_target
        out = img * np.float32(self.gain) * self.wb.astype(np.float32)[None, None]
        dt = 1.0 / self.fps
        self.gain += (1 - np.exp(-dt / c.ae_tau_s)) * (g_target - self.gain)
        self.wb = self.wb + (1 - np.exp(-dt / c.wb_tau_s)) * (wb_target - self.wb)
        return out
