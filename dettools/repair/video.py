"""`det repair --method diffusion|regress`: reconstruct the frames of each detected anomalous
interval from the valid video around it, and read the angle on the repaired video.

For each interval (S, E) of /fdd/intervals:
1. the block's window (crops.Window): the marker's centre on valid frames, interpolated
   across the interval;
2. the crops of Clip_A's last `context` frames and Clip_B's first `context` frames are encoded,
   z_t = E(v_t); the denoiser fills the latents of frames S..E-1 (N samples for diffusion, one
   prediction for regress), D decodes them: by default as the warp prior's pixels plus what
   the model changed in them, warp + D(z) - D(E(warp)), so D's own round-trip error cancels
   where the model keeps the prior (--decode residual; _fill);
3. each repaired crop is pasted back over a background made from frames S-1 and E with their
   blocks inpainted away (crops.py).

Writes /camera/repaired/<method> (foxglove.CompressedImage, every frame: the original JPEG
bytes outside the intervals, sample 0's reconstruction inside) and /angle/<method>, ArUco's angle
on the repaired frames in the IMU's convention (the sign and offset fitted on valid frames,
as `det track` does). With --samples N > 1 ArUco reads every sample; inside the intervals the
angle is the median over the samples where the marker was read, with the 5% and 95% quantiles
(low_deg, high_deg) and the count; never an average of pixels. A repaired frame on which ArUco
reads no sample gets the interpolation of the method's own angles on either side, with
samples = 0, so every frame has an angle and the score covers the whole interval.

An interval at the very start (no Clip_A) or end (no Clip_B) of the log takes the missing side's
context from the other side's nearest frame repeated: the model has only seen two-sided gaps,
so such a repair holds the last seen pose (docs/repair.md).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from dettools import topics, vision
from dettools.errors import ConfigError, InputError
from dettools.log import messages
from dettools.log.reader import LogReader
from dettools.log.writer import LogWriter, provenance
from dettools.models import shipped
from dettools.repair import DECODES
from dettools.repair import crops as crops_
from dettools.repair.angles import MIN_VALID
from dettools.repair.baselines import METHODS
from dettools.repair.model import load
from dettools.repair.train import to_bgr, to_tensor
from dettools.track import TrackConfig, align, markers, valid_mask

LEARNED = ("diffusion", "regress")
DECODE_BATCH = 8  # crops D decodes at once (_fill)
DEFAULT_MODELS = {m: shipped(f"sim-{m}") for m in LEARNED}


def repair_video(log: str | Path, method: str, out: str | Path, model_path: str | Path | None = None, samples: int = 1,
                 seed: int = 0, steps: int = 10, prior: str | None = None, strength: float = 1.0, decode: str = DECODES[0],
                 force: bool = False, progress=None, origin: str | Path | None = None) -> dict:
    """Write `out`: `log` plus /camera/repaired/<method> and /angle/<method>. origin: the log the
    provenance names, when `log` is an intermediate of `repair()`.

    prior: "blend" (the straight blend of the gap's end latents, the paper's form) or an angle
    baseline (baselines.METHODS) whose fill of the valid frames' yaw turns the nearest valid
    crops into a warp prior (_warp_prior); None: what the model was trained with (its
    metadata; "blend" for a model from before the warp prior). strength: where the diffusion
    chain starts (1 = pure noise; < 1 from the noised prior, SDEdit). decode: "residual" (the
    warp prior's pixels plus what the model changed, D(z) - D(E(warp)); _fill) or "direct"
    (D(z) alone); with the blend prior there is no warp and both are D(z)."""
    if method not in LEARNED:
        raise InputError(log, f"unknown learned method {method!r}")
    if samples < 1:
        raise InputError(log, f"--samples must be >= 1, got {samples}")
    if not 0.0 < strength <= 1.0:
        raise ConfigError("strength", "in (0, 1]", strength)
    if decode not in DECODES:
        raise ConfigError("decode", " or ".join(DECODES), decode)
    model_path = Path(model_path) if model_path else DEFAULT_MODELS[method]
    model, meta, _ = load(model_path)
    prior = prior or meta.get("train", {}).get("prior", "blend")
    if prior != "blend" and prior not in METHODS:
        raise ConfigError("prior", f"'blend' or one of {', '.join(METHODS)}", prior)
    if model.cfg.mode != method:
        raise InputError(model_path, f"is a {model.cfg.mode} model, not {method}")
    if method == "regress":
        samples = 1  # deterministic: one prediction
    img_topic, ang_topic = topics.repaired_image(method), topics.angle(method)
    gen = torch.Generator().manual_seed(seed)
    with LogReader(log) as r:
        r.require(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE)
        if topics.FDD_INTERVALS not in r.channels():
            raise InputError(log, f"no {topics.FDD_INTERVALS}: run `det detect` first")
        for t in (img_topic, ang_topic):
            if t in r.channels():
                raise InputError(log, f"already has {t}")
        n = r.count(topics.CAMERA_IMAGE)
        intervals = [(iv.start_frame, min(iv.end_frame, n)) for iv in r.intervals(topics.FDD_INTERVALS)]
        valid = valid_mask(r, n)
        # one decoding pass: the marker on every frame (the window, and the angle outside the
        # intervals), and the JPEG bytes of the frames each interval needs (its context, its two
        # plates; not its own frames, which the model ignores): compressed, so memory grows by
        # about 0.1 MB a kept frame, not 1.5
        K = model.cfg.context
        need = set()
        for s, e in intervals:
            need.update(range(max(0, s - K), s), range(e, min(n, e + K)), {s - 1, e})
        kept: dict[int, bytes] = {}

        def keep(i, msg, img):
            if i in need:
                kept[i] = msg.data
            if progress:
                progress(i + 1, 2 * n)

        times, corners, dictionary, marker_id = markers(r, topics.CAMERA_IMAGE, TrackConfig(), on_frame=keep)
        ok = ~np.isnan(corners[:, 0, 0])
        try:
            win = crops_.Window.from_markers(corners.mean(axis=1), vision.side(corners), valid)
        except ValueError:
            raise InputError(log, "the marker is never found on a valid frame") from None
        yaw = vision.yaw(corners)
        fit = align(r, times, yaw)
        R = model.cfg.resolution
        okv = ok & valid
        ynw = vision.unwrap(yaw, okv)  # the valid yaws, one continuous turn
        tsec = (np.asarray(times, np.float64) - times[0]) / 1e9
        det = vision.make_detector(dictionary)
        quality = int(r.session().get("jpeg_quality", 90) or 90)
        # the model, interval by interval; what is kept of each repaired frame is sample 0's
        # image message (to write) and every sample's yaw. Window.from_markers found a valid
        # frame, so every interval has at least one plate (frame s - 1 or e)
        written: dict[int, bytes] = {}  # frame -> the /camera/repaired/<method> message
        yaw_s: dict[int, np.ndarray] = {}  # frame -> (samples,) yaw deg, NaN where ArUco read nothing
        for s, e in intervals:
            frames = {i: messages.decode_image(kept[i]) for i in [*range(max(0, s - K), s), *range(e, min(n, e + K))] if i in kept}
            crop = {i: win.crop(img, i, R) for i, img in frames.items()}
            plates = {i: crops_.without_block(frames[i], corners[i] if ok[i] else None, win.side) for i in (s - 1, e) if i in frames}
            wp = None if prior == "blend" else _warp_prior(crop, frames, corners, win, ynw, okv, tsec, s, e, K, R, METHODS[prior])
            out_crops = _fill(model, crop, s, e, n, K, samples, gen, steps, *(wp or (None, None)), strength=strength,
                              residual=decode == "residual")
            bg_a = plates.get(s - 1, plates.get(e))
            bg_b = plates.get(e, bg_a)
            for j, i in enumerate(range(s, e)):
                w = (j + 1) / (e - s + 1)
                bg = cv2.addWeighted(bg_a, 1 - w, bg_b, w, 0)
                x0, y0, x1, y1 = _around(win.centre[i], win.side, bg.shape)
                # sample 0 on the whole frame, to write; ArUco reads each sample in the box
                # round the pasted crop (the rest of the frame is the same for every sample)
                full = crops_.paste(bg, out_crops[0][j], win.centre[i], win.side)
                written[i] = messages.encode_image(int(times[i]), full, quality)
                box, at = bg[y0:y1, x0:x1], win.centre[i] - (x0, y0)
                yaw_s[i] = np.array([_yaw(det, full[y0:y1, x0:x1], marker_id)]
                                    + [_yaw(det, crops_.paste(box, out_crops[k][j], at, win.side), marker_id) for k in range(1, samples)])
            del frames, crop, plates
        kept.clear()
        ang = _angles(yaw, yaw_s, fit, n)
        params = {"method": method, "model": str(model_path), "model_command": meta.get("command", ""), "samples": samples, "seed": seed,
                  "steps": steps, "prior": prior, "strength": strength, "decode": decode, "window_side_px": round(win.side, 1), "dictionary_used": dictionary, "marker_id_used": marker_id, **fit}
        prov = provenance("det repair", params, [origin or log, model_path])
        with LogWriter(out, force=force, provenance=prov, inputs=[log], expected_bytes=2 * Path(log).stat().st_size) as w_:
            def on_frame(i, msg):
                t = msg.log_time
                if i in written:
                    w_.write_image(img_topic, t, written[i], frame=i)
                else:
                    w_.write(img_topic, topics.SCHEMA_IMAGE, msg.data, t, sequence=i)
                if ang[i] is not None:
                    w_.write_angle(ang_topic, _angle_msg(t, i, ang[i]))
                if progress:
                    progress(n + i + 1, 2 * n)

            w_.copy_forward(r, on_frame, frame_topic=topics.CAMERA_IMAGE)
            w_.add_pass(prov)
    inside = [i for s, e in intervals for i in range(s, e)]
    read = sum(1 for i in inside if ang[i] is not None and ang[i][3] != 0)
    return {"intervals": len(intervals), "frames_repaired": len(inside), "marker_read": read, "samples": samples, **fit}


def _warp_prior(crop: dict, frames: dict, corners: np.ndarray, win, ynw: np.ndarray, okv: np.ndarray, tsec: np.ndarray, s: int,
                e: int, K: int, R: int, fill) -> tuple[np.ndarray, np.ndarray] | None:
    """The warp prior of gap s..e-1: for each gap frame, the nearest valid crops before and after
    the gap turned about their marker to the yaw that `fill` (an angle baseline) gives from the
    valid frames within crops.PRIOR_SPAN of the gap, blended by the frame's place in the gap.
    Returns it twice: (e - s, R, R, 3) uint8 from the R x R crops (what E encodes) and
    (e - s, P, P, 3) uint8 from the same squares at the frame's own resolution, P = the window's
    side in pixels (what residual decoding adds the model's change to, _fill). None where no
    basis (fewer than MIN_VALID valid yaws there, or no valid crop near the gap)."""
    src = [i for i in range(s - 1, max(-1, s - K - 1), -1) if i in crop and okv[i]][:1]
    src += [i for i in range(e, e + K) if i in crop and okv[i]][:1]
    if not src or okv.sum() < MIN_VALID:
        return None
    near = okv.copy()  # the valid yaws within PRIOR_SPAN frames of the gap
    near[: max(0, s - crops_.PRIOR_SPAN)] = False
    near[e + crops_.PRIOR_SPAN :] = False
    if near.sum() < MIN_VALID:
        return None
    target = fill(tsec[near], ynw[near], tsec[s:e])  # (e - s,) deg, the prior's yaw
    P = crops_.side_px(win.side)

    def turned(size: int, crop_of) -> np.ndarray:
        return crops_.warp([(crop_of(i), crops_.in_crop(corners[i].mean(axis=0), win.centre[i], win.side, size), ynw[i]) for i in src], target)

    return turned(R, crop.get), turned(P, lambda i: win.crop(frames[i], i, P))


def _fill(model, crop: dict, s: int, e: int, n: int, K: int, samples: int, gen, steps: int, warp=None, warp_full=None,
          strength: float = 1.0, residual: bool = True) -> list[np.ndarray]:
    """Repaired crops of frames s..e-1 for each sample: a list of (e - s, R, R, 3) uint8, or of
    _Composite (crop j by index) with residual decoding. `warp` (e - s, R, R, 3), encoded, is
    the prior of the gap's latents (model.sample).

    residual (with a warp): each crop is warp + D(z) - D(E(warp)), the prior's own pixels plus
    what the model changed in them. D's round trip turns the marker by about 0.6 deg (its
    error, not the model's); where z keeps the prior that error cancels and the marker is the
    valid crop's, turned exactly; where z moves away, the change is D's. With `warp_full`
    (e - s, P, P, 3), the same prior at the frame's resolution (repair_video always gives it),
    the crops are P x P: warp_full plus the change D(z) - D(E(warp)) resized to P, so the
    prior's marker is not resampled to R and back before ArUco reads it. docs/repair.md."""
    before = list(range(max(0, s - K), s))
    after = list(range(e, min(n, e + K)))
    # a missing side (both cannot be: repair_video found a valid frame): the other side's nearest frame, repeated (see the module's docstring)
    before = before or [after[0]] * K
    after = after or [before[-1]] * K
    with torch.no_grad():  # the gap frames' own latents are ignored (model.sample): zeros, not E of the anomaly
        zc = model.encode(to_tensor(np.stack([crop[i] for i in before + after])))  # (2K, C, h, w)
        z = torch.cat([zc[: len(before)], zc.new_zeros(e - s, *zc.shape[1:]), zc[len(before) :]])  # (T, C, h, w)
    gap = torch.zeros(len(z), dtype=torch.bool)
    gap[len(before) : len(before) + e - s] = True
    zb = z[None].expand(samples, *z.shape).clone()
    gb = gap[None].expand(samples, -1).clone()
    prior = None
    if warp is not None:
        xw = to_tensor(warp)  # (e - s, 3, R, R)
        with torch.no_grad():
            zw = model.encode(xw)  # (e - s, C, h, w): E(warp)
            prior = z.clone()
            prior[gap] = zw
        prior = prior[None].expand(samples, *z.shape)
    filled = model.sample(zb, gb, generator=gen, steps=steps, prior=prior, strength=strength)  # (N, T, C, h, w)
    x = _decode(model, filled[:, gap].reshape(-1, *z.shape[1:]))  # (N (e - s), 3, R, R), sample-major
    if warp is not None and residual:
        change = (x - _decode(model, zw).repeat(samples, 1, 1, 1)) * 127.5  # D(z) - D(E(warp)), (N (e - s), 3, R, R), grey levels
        change = change.permute(0, 2, 3, 1).numpy()  # (N (e - s), R, R, 3)
        base = warp if warp_full is None else warp_full
        return [_Composite(base, change[k * (e - s) : (k + 1) * (e - s)]) for k in range(samples)]
    return [to_bgr(x[k * (e - s) : (k + 1) * (e - s)]) for k in range(samples)]


class _Composite:
    """One sample's repaired crops at the frame's resolution, made one at a time (_fill):
    crop j is warp_full[j] (P, P, 3) uint8 plus change[j] (R, R, 3) float32, grey levels,
    resized to P (P = R without warp_full). Lazily: all N samples' crops of P x P at once
    (P = 348 px on make bench's log) would hold about 0.1 GB for 8 draws over a 1 s gap."""

    def __init__(self, warp_full: np.ndarray, change: np.ndarray):
        self.warp_full, self.change = warp_full, change

    def __len__(self) -> int:
        return len(self.change)

    def __getitem__(self, j: int) -> np.ndarray:
        P = self.warp_full.shape[1]
        up = cv2.resize(self.change[j], (P, P), interpolation=cv2.INTER_LINEAR)
        return cv2.add(self.warp_full[j], up, dtype=cv2.CV_8U)  # saturating, rounded


def _decode(model, z: torch.Tensor) -> torch.Tensor:
    """D on (M, C, h, w) latents -> (M, 3, R, R), DECODE_BATCH at a time: D's full-resolution
    activations are 2 MB a crop and channel, and a whole gap's worth (8 samples x 30 frames:
    0.5 GB a layer) runs out of cache; decoding 8 at a time took make bench's 8 x 20 row from
    11.2-11.9 s to 4.8-5.4 s (docs/repair.md, "Speed and the defaults")."""
    with torch.no_grad():
        return torch.cat([model.decode(z[k : k + DECODE_BATCH]) for k in range(0, len(z), DECODE_BATCH)])


def _around(centre, side: float, shape) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1): the box ArUco reads a repaired frame in, the pasted crop's square with
    a quarter of its side to spare each way, within the frame. ArUco's thresholds are in pixels,
    so it reads the marker there as it would in the whole frame, at a fraction of the cost."""
    h, w = shape[:2]
    r = 0.75 * side
    x0, y0 = max(0, int(np.floor(centre[0] - r))), max(0, int(np.floor(centre[1] - r)))
    x1, y1 = min(w, int(np.ceil(centre[0] + r)) + 1), min(h, int(np.ceil(centre[1] + r)) + 1)
    return x0, y0, max(x1, x0 + 1), max(y1, y0 + 1)


def _yaw(det, frame: np.ndarray, marker_id: int | None) -> float:
    m = vision.detect(det, cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), marker_id)
    return np.nan if m is None else m.angle_deg


def _angles(yaw: np.ndarray, yaw_s: dict, fit: dict, n: int) -> list:
    """Per frame None or (angle, low, high, count) in the IMU's convention. Each sample's yaws
    are unwrapped into the valid frames' series before the median is taken."""
    outside = np.ones(n, bool)
    outside[list(yaw_s)] = False
    base = vision.unwrap(yaw, outside)
    ok = ~np.isnan(base)
    out: list = [None] * n
    for i in np.flatnonzero(ok):
        out[i] = (fit["sign"] * base[i] + fit["offset_deg"], None, None, None)
    if not yaw_s:
        return out
    ref = np.interp(np.arange(n), np.flatnonzero(ok), base[ok]) if ok.any() else np.zeros(n)
    for i, ys in yaw_s.items():
        got = ys[~np.isnan(ys)]
        if got.size == 0:
            continue
        got = ref[i] + (got - ref[i] + 180.0) % 360.0 - 180.0  # the turn nearest the valid series
        a = fit["sign"] * got + fit["offset_deg"]
        if got.size == 1 and len(ys) == 1:
            out[i] = (float(a[0]), None, None, None)
        else:
            out[i] = (float(np.median(a)), float(np.quantile(a, 0.05)), float(np.quantile(a, 0.95)), int(got.size))
    # repaired frames where ArUco read no sample: the method's own angles on either side,
    # interpolated, with samples = 0 so a reader can tell them apart (docs/repair.md)
    have = np.array([a is not None for a in out])
    if have.any():
        vals = np.array([a[0] if a is not None else np.nan for a in out])
        for i in yaw_s:
            if out[i] is None:
                out[i] = (float(np.interp(i, np.flatnonzero(have), vals[have])), None, None, 0)
    return out


def _angle_msg(t: int, i: int, a: tuple) -> messages.Angle:
    return messages.Angle(t, a[0], frame=i, low_deg=a[1], high_deg=a[2], samples=a[3])
