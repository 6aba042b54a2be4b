"""The live chain, one frame at a time: online FDD (detect/online.py), the marker found once and
followed (vision.detect round its last corners), the tracked angle aligned in the IMU's
convention from the first valid second, the causal fill at each lag (repair/series/causal.py),
and the hand (replay/) following /live/angle, and with --frames the repaired frames (live/frames.py).
Chain.frame() takes one captured frame and gives
the messages it adds; the caller writes them (live/__init__.py)."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from dettools import topics, vision
from dettools.detect import decode_scale_for
from dettools.detect.config import FddConfig
from dettools.detect.flags import DROPPED
from dettools.detect.online import OnlineFdd
from dettools.lens import Lens
from dettools.log import messages
from dettools.repair.evidence.readings import VARIANCE
from dettools.repair.series.causal import CausalFill
from dettools.track import Alignment, fit_sign_offset
from dettools.turns import nearest_turn

ALIGN_FRAMES = 30  # valid frames the sign and offset are fitted on (the first valid second)
# --frames: decoded images held for the frames still waiting for their /live/angle (the
# alignment's first second); past this many the oldest is written as captured when its angle comes
PENDING_IMAGES = 90
FULL_SEARCH_EVERY = 5  # frames inside an open interval between two searches of the whole frame for the marker


@dataclass
class Out:
    """A message the chain adds: topic, schema name, serialized data, log_time (the capture time
    of the frame it is about), and the frame index as its sequence."""

    topic: str
    schema: str
    data: bytes
    log_time: int
    sequence: int = 0


@dataclass
class _Align:
    """The causal alignment: marker yaw -> angle, fitted once on the first ALIGN_FRAMES valid
    frames against the IMU (sign +1, offset 0 without an IMU)."""

    lens: Lens | None
    pending: list = field(default_factory=list)  # (t_ns, screen yaw, centre) of the valid frames so far
    fit: Alignment | None = None
    info: dict = field(default_factory=dict)

    def add(self, t_ns: int, yaw: float, centre: np.ndarray, imu: tuple[list, list], has_imu: bool, side: float) -> None:
        if self.fit is not None:
            return
        self.pending.append((t_ns, yaw, centre))
        if not has_imu:
            self.fit, self.info = Alignment(lens=self.lens, side_px=side), {"sign": 1, "offset_deg": 0.0, "aligned": False}
            return
        ti, ai = imu
        pairs = [p for p in self.pending if ti and ti[0] <= p[0] <= ti[-1]]  # the frames the IMU has come in round
        if len(pairs) < ALIGN_FRAMES:
            return
        t = np.array([p[0] for p in pairs], float)
        base = Alignment(lens=self.lens, side_px=side)
        top = base.from_above(np.array([p[1] for p in pairs]), np.array([p[2] for p in pairs]))
        sign, offset, rms = fit_sign_offset(top, np.interp(t, np.array(ti, float), np.array(ai, float)))
        self.fit = Alignment(sign, offset, self.lens, side)
        self.info = {"sign": sign, "offset_deg": round(offset, 4), "residual_deg": round(rms, 4), "fit_frames": len(t), "aligned": True}


class Chain:
    """The live chain of one session (module docstring). shape: the frames' (H, W); fps: the
    camera's rate; lags: the fixed lags (frames) of the live angles; fdd: the FDD settings;
    session: the session record (its lens); q: {lag: the band's quantile} (calibration.quantiles); has_imu: whether an IMU will come (the alignment
    waits for it); hand: a live replay (live/hand.py) or None; frames: the repaired frames
    (live/frames.LiveFrames) or None."""

    def __init__(self, shape: tuple[int, int], fps: float, lags: tuple[int, ...], fdd: FddConfig, session: dict, q: dict,  # noqa: PLR0913
                 has_imu: bool, hand=None, frames=None):
        self.scale = decode_scale_for(min(shape), fdd.decode_scale)
        small = (-(-shape[0] // self.scale), -(-shape[1] // self.scale))  # the reduced decode's size (messages.decode_image)
        self.fdd = OnlineFdd(fdd, small, self.scale)
        self.cfg, self.lags, self.hand = fdd, lags, hand
        self.fills = {lag: CausalFill(1.0 / fps, lag) for lag in lags}
        self.q = q  # {lag: the band's calibrated quantile} (live/calibration.py); a lag without one has no band
        self.align = _Align(Lens.of_session(session))
        self.detector, self.marker_id = None, fdd.marker_id
        self.last_corners, self.last_yaw = None, None
        self.seen_corners = None  # the marker's corners where it was last found
        self.imu: tuple[list, list] = ([], [])
        self.has_imu = has_imu
        self.times: dict[int, int] = {}  # frame -> capture time, for the lagged estimates
        self.sides: list[float] = []
        self.waiting: list = []  # the frames since the start while the alignment is not fitted: ((yaw, centre) or None, anomalous, reason)
        self.frames = frames
        self.period_ns, self.prev_t = int(round(1e9 / fps)), None  # the camera's frame period; the last frame's capture time
        self.pending: dict[int, tuple] = {}  # --frames: frame -> (its message, image, corners or None, anomalous) until its /live/angle

    def imu_sample(self, t_ns: int, angle: float) -> None:
        if self.align.fit is None:  # the alignment's pairs need the IMU over the first valid second only
            self.imu[0].append(t_ns)
            self.imu[1].append(angle)

    def _marker(self, i: int, gray: np.ndarray):
        """The marker on frame i (found once: the first frame where a known dictionary shows
        one; then followed round its last corners), or None. While an interval is open only
        the square round the corners last seen is searched, the whole frame every
        FULL_SEARCH_EVERY frames: an anomalous frame's reading is evidence only, and the whole
        frame's two tries through impulse noise cost most of a frame period."""
        if self.detector is None:
            found = vision.autodetect([gray]) if self.cfg.dictionary is None else (self.cfg.dictionary, self.marker_id)
            if found is None:
                return None
            self.detector, self.marker_id = vision.make_detector(found[0]), found[1]
            if self.frames is not None:
                self.frames.detector, self.frames.marker_id = self.detector, self.marker_id
        if self.fdd.open_since is not None and self.seen_corners is not None and i % FULL_SEARCH_EVERY:
            m = vision.detect_near(self.detector, gray, self.marker_id, self.seen_corners)
        else:
            m = vision.detect(self.detector, gray, self.marker_id, self.last_corners)
        if m is not None:
            self.seen_corners = m.corners
        return m

    def frame(self, i: int, t_ns: int, data: bytes) -> list[Out]:
        """Frame i captured at t_ns (its JPEG in a serialized CompressedImage): the messages it adds."""
        img = messages.decode_image(data)
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        m = self._marker(i, gray)
        self.last_corners = None if m is None else m.corners
        # FDD on the frame decoded at 1/scale of its side, as det detect reads it
        small = img if self.scale == 1 else messages.decode_image(data, self.scale)
        small_gray = gray if self.scale == 1 else cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        dec = self.fdd(i, t_ns, small, small_gray, None if m is None else m.corners)
        out = [Out(topics.LIVE_FDD_SCORE, topics.SCHEMA_FDD_SCORE, messages.fdd_score(t_ns, i, dec.d, dec.impulses, dec.roi, dec.anomalous), t_ns, i)]
        if dec.closed is not None:
            out.append(Out(topics.LIVE_FDD_INTERVALS, topics.SCHEMA_INTERVAL, dec.closed.encode(), dec.closed.start_ns))
        self.times[i] = t_ns
        out += self._dropped(i, t_ns)
        if self.frames is not None:
            self.pending[i] = (data, img, None if m is None else m.corners, dec.anomalous)
            if len(self.pending) > PENDING_IMAGES:  # the alignment still waits: the oldest keeps its message, not its image
                k = next(k for k, v in self.pending.items() if v[1] is not None)
                self.pending[k] = (self.pending[k][0], None, None, False)
        for item in self._measure(i, t_ns, m, dec):
            out += self._take(item)
        return out

    def _dropped(self, i: int, t_ns: int) -> list[Out]:
        """Frames the camera dropped before frame i (its capture more than gap_ratio periods after
        the last one's): the interval of no frame that det detect writes for such a gap, and the
        missing periods queued for the fills, so their clock stays the camera's."""
        prev, self.prev_t = self.prev_t, t_ns
        if prev is None or self.cfg.gap_ratio <= 0 or t_ns - prev <= self.cfg.gap_ratio * self.period_ns:
            return []
        missing = max(1, round((t_ns - prev) / self.period_ns) - 1)
        self.waiting.append(("gap", missing))
        iv = messages.Interval(i, i, prev + self.period_ns, t_ns, DROPPED, {"missing_frames": missing, "gap_ms": round((t_ns - prev) / 1e6, 2)})
        return [Out(topics.LIVE_FDD_INTERVALS, topics.SCHEMA_INTERVAL, iv.encode(), iv.start_ns)]

    def _take(self, item: tuple) -> list[Out]:
        """One waiting item into the fills: a frame's (z, extra, clean), or ("gap", m) periods without one."""
        if item[0] == "gap":
            for fill in self.fills.values():
                fill.skip(item[1])
            return []
        return self._push(*item)

    def _push(self, z: float | None, extra: float, clean: bool) -> list[Out]:
        """One frame's measurement into every fill: the live angles it gives (and the hand's step)."""
        out = []
        for lag, fill in self.fills.items():
            e = fill.push(z, extra, clean)
            if e is None:
                continue
            lo, hi = (None, None) if e.tracked or lag not in self.q else CausalFill.band(e, self.q[lag])
            a = messages.Angle(self.times[e.i], e.angle, frame=e.i, low_deg=lo, high_deg=hi, band=None if lo is None else "filter")
            out.append(Out(topics.live_angle(lag), topics.SCHEMA_ANGLE, a.encode(), a.t_ns, e.i))
            if lag == 0 and self.hand is not None:
                out += self.hand.step(e.i, self.times[e.i], e.angle)
            if lag == 0 and self.frames is not None:
                out += self._repaired(e.i, e.angle)
        if not self.waiting:  # the times every lag is done with
            for k in [k for k in self.times if k < min(f.n for f in self.fills.values()) - max(self.lags) - 1]:
                del self.times[k]
        return out

    def _repaired(self, i: int, angle: float) -> list[Out]:
        """Frame i on /live/camera/repaired: as captured where it is clean (and the reference
        from then on, with its marker), redrawn at its live angle where it is anomalous (as
        captured while nothing can be drawn from); nothing for a frame not processed."""
        got = self.pending.pop(i, None)
        if got is None:
            return []
        data, img, corners, anomalous = got
        t = self.times[i]
        if not anomalous and corners is not None:
            self.frames.clean(img, corners)
        drawn = self.frames.draw(t, angle, self.align.fit) if anomalous else None
        return [Out(topics.LIVE_REPAIRED_IMAGE, topics.SCHEMA_IMAGE, data if drawn is None else drawn, t, i)]

    def skip(self, i: int, t_ns: int) -> list[Out]:
        """Frame i recorded but not processed (the chain fell behind): the fills step on with no
        measurement, so every later frame keeps its index; the live angles that gives."""
        self.times[i] = t_ns
        out = self._dropped(i, t_ns)  # a gap before it first
        self.waiting.append(None)
        if self.align.fit is not None:
            for item in self._flush():
                out += self._take(item)
        return out

    def _measure(self, i: int, t_ns: int, m, dec) -> list[tuple[float | None, float, bool]]:
        """The (z, the variance it adds, clean) to push for the causal fill: none until the
        alignment is fitted (the frames wait, and are pushed in order once it is: the filter
        starts from the first valid second, not after it); then this frame's (and the waiting
        ones'). z: the tracked angle on a clean frame with the marker; ArUco's reading on an
        anomalous one but a frozen one (the raw evidence); none without a marker."""
        reading = None
        if m is not None:
            yaw = float(vision.yaw(m.corners[None])[0])
            yaw = yaw if self.last_yaw is None else float(nearest_turn(yaw, self.last_yaw))
            self.last_yaw = yaw
            centre = m.corners.mean(axis=0)
            reading = (yaw, centre)
            if not dec.anomalous:
                if len(self.sides) < ALIGN_FRAMES:
                    self.sides.append(float(vision.side(m.corners[None])[0]))
                self.align.add(t_ns, yaw, centre, self.imu, self.has_imu, float(np.median(self.sides)))
        self.waiting.append((reading, dec.anomalous, dec.reason))
        return self._flush() if self.align.fit is not None else []

    def _flush(self) -> list[tuple]:
        got, self.waiting = self.waiting, []
        return [(None, 0.0, False) if w is None else w if w[0] == "gap" else self._z(*w) for w in got]

    def _z(self, reading, anomalous: bool, reason: str) -> tuple[float | None, float, bool]:
        if reading is None or (anomalous and reason == "frozen"):  # no marker, or the last frame's again (stale)
            return None, 0.0, False
        angle = float(self.align.fit.angle(np.array(reading[0]), reading[1]))
        return (angle, 0.0, True) if not anomalous else (angle, VARIANCE["raw"], False)
