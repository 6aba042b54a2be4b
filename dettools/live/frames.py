"""`det live --frames`: /live/camera/repaired, every processed frame as the live chain sees it,
each anomalous frame redrawn with the block at its /live/angle.

The drawing is the frame repair's warp prior (repair/frames/diffusion/pipeline.py) made causal:
the last clean frame with the marker is the reference, its block inpainted away once per
interval for the background (crops.without_block) and its crop round the marker (the window of
CROP_SIDES marker sides, at the frame's own resolution) turned about the marker to the screen
yaw that /live/angle shows at the reference's place (Alignment.yaw) and pasted back, feathered
(crops.paste). Offline, that warp is what the denoiser starts from and, where the model keeps
it, what residual decoding writes; the denoiser itself is not run live (docs/live.md: its cost
per frame on a CPU). The block is drawn where it was last seen: the live fill estimates the
angle, not the block's path.

ArUco reads every drawn frame back in the box round the pasted crop (crops.around), so
/live/stats and the run's summary say how many of them a tracker reads and how far its reading
is from the angle drawn.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from dettools import vision
from dettools.log import messages
from dettools.repair.frames import crops as crops_
from dettools.turns import wrap


@dataclass
class _Reference:
    """The last clean frame with the marker: image (H, W, 3) BGR, its marker's corners (4, 2)
    px and screen yaw (deg); built once per interval: the background (its block inpainted
    away), the crop (P, P, 3) round the marker, P the window's side in pixels."""

    image: np.ndarray
    corners: np.ndarray
    yaw: float
    plate: np.ndarray | None = None
    crop: np.ndarray | None = None


@dataclass
class LiveFrames:
    """The repaired frames of one live session. quality: the JPEG quality they are written at
    (the session's); detector, marker_id: what reads them back."""

    quality: int
    detector: object = None
    marker_id: int | None = None
    ref: _Reference | None = None
    side: float = 0.0  # the window's side (px): CROP_SIDES marker sides, from the first reference
    drawn: int = 0
    read: int = 0
    errors: list = field(default_factory=list)  # deg, ArUco's yaw on each drawn frame read back against the yaw drawn

    def clean(self, image: np.ndarray, corners: np.ndarray) -> None:
        """A clean frame with the marker (corners (4, 2) px): the reference from now on."""
        if not self.side:
            self.side = float(crops_.CROP_SIDES * vision.side(corners[None])[0])
        self.ref = _Reference(image, corners, float(vision.yaw(corners[None])[0]))

    def draw(self, t_ns: int, angle: float, alignment) -> bytes | None:
        """Frame at t_ns redrawn with the block at `angle` (deg, the IMU's convention;
        alignment: the chain's track.Alignment), as a serialized CompressedImage; None where
        no clean frame with the marker has come yet (nothing to draw from)."""
        ref = self.ref
        if ref is None:
            return None
        centre = ref.corners.mean(axis=0)
        P = crops_.side_px(self.side)
        if ref.plate is None:  # once per reference: the first anomalous frame after it
            ref.plate = crops_.without_block(ref.image, ref.corners, self.side)
            ref.crop = crops_.crop_at(ref.image, centre, self.side, P)
        target = float(alignment.yaw(np.array(angle), centre))
        mid = ((P - 1) / 2, (P - 1) / 2)  # the marker's centre in the crop: the crop is centred on it
        full = crops_.paste(ref.plate, crops_.rotate(ref.crop, mid, target - ref.yaw), centre, self.side)
        self.drawn += 1
        self._read_back(full, centre, target)
        return messages.encode_image(t_ns, full, self.quality)

    def summary(self) -> dict:
        """repaired_drawn, repaired_read (frames ArUco read back), and the read-back error's
        RMS and largest (deg) over them."""
        e = np.abs(self.errors) if self.errors else np.array([np.nan])
        return {"repaired_drawn": self.drawn, "repaired_read": self.read, "repaired_read_rms_deg": float(np.sqrt(np.nanmean(e**2))),
                "repaired_read_max_deg": float(np.nanmax(e))}

    def _read_back(self, full: np.ndarray, centre: np.ndarray, target: float) -> None:
        if self.detector is None:
            return
        x0, y0, x1, y1 = crops_.around(centre, self.side, full.shape)
        m = vision.detect(self.detector, cv2.cvtColor(full[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY), self.marker_id)
        if m is not None:
            self.read += 1
            self.errors.append(float(wrap(m.angle_deg - target)))
