"""FDD's settings: one frozen dataclass, checked on construction, and the two presets."""

from __future__ import annotations

from dataclasses import dataclass, replace

from dettools import topics, vision
from dettools.errors import check


@dataclass(frozen=True)
class FddConfig:
    """Settings of Frame-Difference Detection (docs/fdd.md says why each default).

    Sizes are in pixels of a `reference_side` x `reference_side` frame (the paper's 720) and
    scale with the frame: B, tolerance_px with its side, P and impulse_pixels with its area.
    """

    border: int = 50  # B: width of the edge mask M
    threshold: int = 10  # T, grey levels a pixel must differ by (paper: 100)
    pixels: int = 1000  # P: differing mask pixels that make a frame anomalous
    k: int = 3  # consecutive frames without the marker (the ROI) that make an anomaly
    blur_sigma: float = 1.5  # Gaussian blur before differencing (the paper gives no size)
    color: bool = True  # difference each colour channel (any differs); the paper uses grey
    decode_scale: int = 2  # FDD reads each frame decoded at 1/decode_scale of its side (1, 2, 4, 8; less on small frames: detect.decode_scale); the paper: 1
    baseline: str = "running"  # "first" (the paper's first frame) or "running"
    tolerance_px: float = 8.0  # a change explained by a shift of at most this many pixels is none
    backfill: bool = True  # a run of k missing-marker frames is anomalous from its first frame
    impulse_level: int = 0  # grey levels a pixel must stand out of its 3x3 median; 0 = off
    impulse_pixels: int = 1000  # impulse pixels (above the log's own) that make a noisy frame
    merge_gap: int = 2  # runs at most this many valid frames apart are one interval
    min_frames: int = 3  # shorter intervals are dropped
    edge_run_max: int = 60  # frames: longest one-pass run at the log's start or end kept
    gap_ratio: float = 1.6  # frames further apart than this many frame periods have frames dropped between them (0 = off)
    frozen_diff: float = 0.15  # a frame whose mean |grey change| from the one before is under this is frozen (0 = off)
    # image-quality rules (detect/quality.py; not in the paper), each 0 = off
    blur_drop: float = 0.15  # fine detail (hf) this share under its reference: blur
    grain_rise: float = 1.0  # the sensor noise's sigma this share over its reference: Gaussian noise
    smooth_drop: float = 0.5  # the noise's sigma this share under its reference: JPEG blocking, a denoiser
    glare_share: float = 0.05  # this share of the frame newly saturated: glare
    shake_px: float = 8.0  # the picture moved by more than this since the frame before (quality.Shift): shake; runs up to SHAKE_GAP frames apart joined
    quality_frames: int = 60  # the reference: the median over this many frames either side
    onset_ratio: float = 3.0  # a run opens when D > P + onset_ratio * mean(recent D)
    recent_frames: int = 5  # how many frame-to-frame D values "recent" is (the onset rule)
    own_block: float = 2.0  # mask pixels within this many marker sides of the marker don't count (0 = off)
    own_block_jump: float = 0.25  # the marker moving more than this many sides voids that excuse
    reference_side: float = 720.0  # the frame side the pixel sizes above are given at
    dictionary: str | None = None  # ArUco dictionary; None: autodetect
    marker_id: int | None = None  # None: the one seen most often
    image_topic: str = topics.CAMERA_IMAGE  # the frames detect reads

    def __post_init__(self):
        check(self.reference_side > 0, "reference_side", "> 0 pixels", self.reference_side)
        half = self.reference_side / 2
        check(1 <= self.border <= half, "border", f"in [1, {half:g}] pixels (of a {self.reference_side:g}-pixel frame)", self.border)
        check(0 <= self.threshold <= 255, "threshold", "in [0, 255] grey levels", self.threshold)
        check(self.pixels >= 0, "pixels", ">= 0", self.pixels)
        check(self.k >= 1, "k", ">= 1 frames", self.k)
        check(self.decode_scale in (1, 2, 4, 8), "decode_scale", "1, 2, 4 or 8 (a frame decoded at 1/decode_scale of its side)", self.decode_scale)
        check(self.blur_sigma >= 0, "blur_sigma", ">= 0", self.blur_sigma)
        check(self.baseline in ("first", "running"), "baseline", "'first' or 'running'", self.baseline)
        check(0 <= self.tolerance_px <= 50, "tolerance_px", "in [0, 50] pixels", self.tolerance_px)
        check(0 <= self.impulse_level <= 255, "impulse_level", "in [0, 255] (0 = off)", self.impulse_level)
        check(self.impulse_pixels >= 0, "impulse_pixels", ">= 0", self.impulse_pixels)
        check(self.merge_gap >= 0, "merge_gap", ">= 0 frames", self.merge_gap)
        check(self.min_frames >= 1, "min_frames", ">= 1 frames", self.min_frames)
        check(self.gap_ratio == 0 or self.gap_ratio > 1, "gap_ratio", "> 1 frame periods (0 = off)", self.gap_ratio)
        check(0 <= self.frozen_diff <= 10, "frozen_diff", "in [0, 10] grey levels (0 = off)", self.frozen_diff)
        check(0 <= self.blur_drop < 1, "blur_drop", "in [0, 1) (0 = off)", self.blur_drop)
        check(self.grain_rise >= 0, "grain_rise", ">= 0 (0 = off)", self.grain_rise)
        check(0 <= self.smooth_drop < 1, "smooth_drop", "in [0, 1) (0 = off)", self.smooth_drop)
        check(0 <= self.glare_share < 1, "glare_share", "in [0, 1) (0 = off)", self.glare_share)
        check(self.shake_px >= 0, "shake_px", ">= 0 pixels (0 = off)", self.shake_px)
        check(self.quality_frames >= 1, "quality_frames", ">= 1 frames", self.quality_frames)
        check(self.edge_run_max >= 0, "edge_run_max", ">= 0 frames", self.edge_run_max)
        check(self.onset_ratio >= 0, "onset_ratio", ">= 0", self.onset_ratio)
        check(self.recent_frames >= 1, "recent_frames", ">= 1 frames", self.recent_frames)
        check(0 <= self.own_block <= 10, "own_block", "in [0, 10] marker sides (0 = off)", self.own_block)
        check(self.own_block_jump >= 0, "own_block_jump", ">= 0 marker sides", self.own_block_jump)
        check(bool(self.image_topic), "image_topic", "a topic name such as /camera/image", self.image_topic)
        if self.dictionary is not None:
            try:
                vision.dictionary(self.dictionary)
            except ValueError:
                check(False, "dictionary", "an OpenCV ArUco dictionary name such as DICT_4X4_50", self.dictionary)


# The paper's values and reading: first-frame baseline, T = 100, the k-th missing frame flagged,
# no frozen-frame, dropped-frame or image-quality rule (the paper has none).
PAPER = FddConfig(border=50, threshold=100, pixels=1000, k=3, baseline="first", backfill=False, impulse_level=0, merge_gap=0,
                  min_frames=1, tolerance_px=0, color=False, decode_scale=1, own_block=0, frozen_diff=0, gap_ratio=0, blur_drop=0, grain_rise=0, smooth_drop=0, glare_share=0,
                  shake_px=0)
DEFAULT = FddConfig(impulse_level=60)
PRESETS = {"default": DEFAULT, "paper": PAPER}


def with_options(preset: str, **overrides) -> FddConfig:
    """A preset with the options a user gave (None = keep the preset's)."""
    return replace(PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None})
