"""`det live`: record a session and run DET on it while it is recorded (docs/live.md).

    sources.py  where the frames and the IMU come from: sim (paced), camera:N|FILE, log:FILE
    chain.py    per frame: online FDD, the marker followed, the aligned angle, the causal fill
    hand.py     the Shadow Hand following /live/angle (--replay)
    frames.py   --frames: each anomalous frame redrawn at its live angle (/live/camera/repaired)
    serve.py    the Foxglove SDK's WebSocket server (--serve)
    here        OnlineConfig, run(): capture on a thread, the chain and the log on this one

The log is what `det record` writes (/camera/image, /imu/angle, the session record and plate;
OUT.part until it is finished, `det recover` after a crash) plus the live topics (topics.py:
/live/angle[/lagN], /live/fdd/score, /live/fdd/intervals, /live/stats, /robot/live/*). Each
live message's log_time is the capture time of the frame it is about, its publish_time the
moment it was ready, on the same clock: latency = publish_time - log_time, read off the log.

    from dettools.live import OnlineConfig, run
    run(OnlineConfig(source="log:session.mcap", lags=(0, 15)), "live.mcap")
"""

from __future__ import annotations

import json
import queue
import threading
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from dettools import topics
from dettools.detect.config import DEFAULT, FddConfig
from dettools.errors import InputError, check
from dettools.live import sources
from dettools.live.calibration import quantiles
from dettools.live.frames import LiveFrames
from dettools.log import messages
from dettools.log.reader import DEFAULT_JPEG_QUALITY
from dettools.log.writer import LogWriter, provenance
from dettools.record.live import stop_on_signals

MAX_BEHIND = 30  # frames waiting for the chain past which a frame is recorded but not processed (dropped)


@dataclass(frozen=True)
class OnlineConfig:
    """source: sim, camera:INDEX|camera:FILE or log:FILE (live/sources.py); imu: a camera's IMU
    (serial:, udp:, csv:); lags: fixed lags (frames) of live angles besides /live/angle (lag
    0), each /live/angle/lag<N>; replay: the hand follows /live/angle; frames: the repaired
    frames, /live/camera/repaired (live/frames.py); serve: [HOST:]PORT of the Foxglove
    server, None for none; coverage: the bands'; calibration: the bands' calibration file
    (live/calibration.py; None: the shipped one); pace: play a log at its own times (False: as
    fast as it is read, the benchmarks' accuracy runs); seconds: stop after this long (None:
    at the source's end, or Ctrl-C)."""

    source: str = "sim"
    imu: str | None = None
    lags: tuple[int, ...] = ()
    replay: bool = False
    frames: bool = False
    serve: str | None = "127.0.0.1:8765"
    coverage: float = 0.9
    calibration: str | None = None
    pace: bool = True
    seconds: float | None = None
    flush_s: float = 1.0
    fdd: FddConfig = field(default=DEFAULT)

    def __post_init__(self):
        sources.parse(self.source)
        check(all(1 <= lag <= 300 for lag in self.lags) and len(set(self.lags)) == len(self.lags), "lags",
              "distinct frame counts in [1, 300] (lag 0 is /live/angle, always written)", self.lags)
        check(0 < self.coverage < 1, "coverage", "in (0, 1)", self.coverage)
        check(self.seconds is None or self.seconds > 0, "seconds", "> 0 (or None)", self.seconds)
        check(0 < self.flush_s <= 3600, "flush_s", "in (0, 3600] seconds", self.flush_s)
        if self.serve is not None:
            from dettools.live.serve import parse_address

            parse_address(self.serve)


class _Session:
    """One live session's writing: every message goes to the log and, with a viewer, to
    Foxglove; the stats of the last second."""

    def __init__(self, w: LogWriter, viewer, clock):
        self.w, self.viewer, self.clock = w, viewer, clock
        self.frames_in = self.processed = self.dropped = 0
        self.latency: list[float] = []  # ms, capture to /live/angle, every frame from the alignment on
        self.repaired_latency: list[float] = []  # ms, capture to /live/camera/repaired (--frames), the same frames
        self.current = -1  # the frame the chain is on
        self.frame_times: list[int] = []  # capture times (ns), every frame
        self.second: list[float] = []
        self.next_stats = None

    def write(self, topic: str, schema: str, data: bytes, log_time: int, sequence: int = 0) -> None:
        now = self.clock.now_ns()
        self.w.write(topic, schema, data, log_time, sequence=sequence, publish_time=max(now, log_time))
        if self.viewer is not None:
            self.viewer.publish(topic, schema, data, log_time)
        if sequence == self.current and topic in (topics.LIVE_ANGLE, topics.LIVE_REPAIRED_IMAGE):  # this frame's own (not one the alignment held back)
            ms = (max(now, log_time) - log_time) / 1e6
            if topic == topics.LIVE_ANGLE:
                self.latency.append(ms)
                self.second.append(ms)
            else:
                self.repaired_latency.append(ms)

    def stats(self, now_ns: int, waiting: int, chain) -> None:
        if self.next_stats is None:
            self.next_stats = now_ns + 1_000_000_000
        if now_ns < self.next_stats:
            return
        self.next_stats += 1_000_000_000
        s = self.second
        msg = {"timestamp": messages.stamp(now_ns), "frames_in": self.frames_in, "processed": self.processed, "dropped": self.dropped,
               "queue": waiting, "viewers": 0 if self.viewer is None else self.viewer.viewers, "interval_open": chain.fdd.open_since is not None}
        if chain.frames is not None:
            msg |= {"repaired_drawn": chain.frames.drawn, "repaired_read": chain.frames.read}
        if s:
            msg |= {"latency_p50_ms": round(float(np.percentile(s, 50)), 3), "latency_p99_ms": round(float(np.percentile(s, 99)), 3)}
        self.second = []
        self.write(topics.LIVE_STATS, topics.SCHEMA_LIVE_STATS, json.dumps(msg, separators=(",", ":")).encode(), now_ns)


def _percentiles(name: str, ms: list[float]) -> dict:
    """{name_p50_ms, name_p99_ms} of `ms` (NaN for none)."""
    a = np.array(ms) if ms else np.array([np.nan])
    return {f"{name}_p50_ms": float(np.nanpercentile(a, 50)), f"{name}_p99_ms": float(np.nanpercentile(a, 99))}


def _truth(w: LogWriter, truth: list, times: list[int], fps: float) -> None:
    """A played log's injected intervals, on the live frames' times (its frames by index)."""
    n = len(times)
    for iv in truth:
        if iv.start_frame >= n:
            continue
        end_ns = times[iv.end_frame] if iv.end_frame < n else times[-1] + int(1e9 / fps)
        w.write_interval(topics.TRUTH_ANOMALY, replace(iv, start_ns=times[iv.start_frame], end_ns=end_ns))


def _warm() -> None:
    """Import and run once, before the first frame, what the chain first needs at an interval's
    onset (the GP: scikit-learn's import alone is about a second, which would hold the chain
    back 30 frames there)."""
    from dettools.repair.series.baselines import gp

    t = np.arange(12) / 30.0
    gp(t, np.sin(t), t[-2:] + 0.1, return_std=True)


def _capture(src: sources.Source, q: queue.Queue, stop: threading.Event) -> None:
    """The capture thread: every event of the source onto q, then None (or the error)."""
    try:
        for ev in src.events:
            q.put(ev)
            if stop.is_set():
                break
        q.put(None)
    except Exception as e:  # handed to the chain's thread, which raises it
        q.put(e)


def run(cfg: OnlineConfig, out: str | Path, *, sim=None, force: bool = False, progress=None) -> dict:
    """Record the session of cfg.source into `out` with the live chain beside it (module
    docstring). sim: the SimConfig of --source sim. progress(frames_in) after each frame.
    Returns the summary: frames, processed, dropped, latency p50/p99 (ms), the intervals FDD
    closed, the alignment, and the hand's RMSE with --replay."""
    from dettools.live.chain import Chain
    from dettools.live.hand import LiveHand
    from dettools.live.serve import Viewer
    from dettools.record.sources import Clock

    src = sources.open_source(cfg.source, sim=sim, imu=cfg.imu, pace=cfg.pace)
    viewer = Viewer(cfg.serve) if cfg.serve is not None else None
    # paced, the capture never waits for the chain (a frame more than MAX_BEHIND back is
    # recorded, not processed); unpaced, it waits (every frame processed, as fast as the chain goes)
    q: queue.Queue = queue.Queue() if cfg.pace else queue.Queue(maxsize=4)
    stop = threading.Event()
    params = {**asdict(cfg), "fdd": asdict(cfg.fdd), **({"sim": asdict(sim)} if sim is not None and cfg.source == "sim" else {})}
    thread = threading.Thread(target=_capture, args=(src, q, stop), daemon=True)
    signals: list[str] = []  # Ctrl-C and SIGTERM end the session between two frames, and the log is finished
    try:
        with stop_on_signals(signals), LogWriter(out, force=force, provenance=provenance("det live", params), partial=True, flush_s=cfg.flush_s) as w:
            w.add_metadata(topics.META_SESSION, src.session)
            w.add_pass(w.provenance)
            if src.plate_png is not None:
                w.add_attachment(topics.ATTACHMENT_BACKGROUND, "image/png", src.plate_png, 0)
            s = _Session(w, viewer, Clock())
            hand = LiveHand(src.fps) if cfg.replay else None  # loaded before the first frame (MuJoCo, the policy: a second)
            if hand is not None:
                w.declare(topics.robot_state(hand.name), topics.SCHEMA_ROBOT_STATE, {**w.provenance, **hand.state_metadata()})
            _warm()
            thread.start()
            chain, intervals = _loop(cfg, src, q, s, progress, hand, Chain, signals)
            stop.set()
            _truth(w, src.truth, s.frame_times, src.fps)
            if chain is None:
                raise InputError(cfg.source, "the source gave no frame")
    finally:
        stop.set()
        if viewer is not None:
            viewer.close()
        if callable(src.close):
            src.close()
    res = {"path": str(out), "frames": s.frames_in, "processed": s.processed, "dropped": s.dropped, "intervals": intervals,
           **_percentiles("latency", s.latency), "alignment": chain.align.info}
    if chain.frames is not None:
        res |= chain.frames.summary() | _percentiles("repaired_latency", s.repaired_latency)
    if hand is not None and hand.errors:
        res["hand_rmse_deg"] = float(np.sqrt(np.mean(np.square(hand.errors))))
    return res


def _loop(cfg: OnlineConfig, src, q: queue.Queue, s: _Session, progress, hand, chain_cls, signals: list):  # noqa: PLR0913
    """The chain's thread: each event written, each frame through the chain (recorded but not
    processed when more than MAX_BEHIND wait). Returns (the chain, the intervals)."""
    st = {"chain": None, "hand": hand, "early": [], "intervals": []}  # early: the IMU samples before the first frame
    i, t_first = 0, None
    while not signals:
        ev = q.get()
        if isinstance(ev, Exception):
            raise ev
        if ev is None:
            break
        if ev[0] == "imu":
            s.write(topics.IMU_ANGLE, topics.SCHEMA_ANGLE, messages.Angle(ev[1], ev[2]).encode(), ev[1])
            if st["chain"] is not None:
                st["chain"].imu_sample(ev[1], ev[2])
            else:
                st["early"].append(ev[1:])
            continue
        _, t_ns, data = ev
        t_first = t_ns if t_first is None else t_first
        if cfg.seconds is not None and t_ns - t_first >= cfg.seconds * 1e9:
            break
        _frame(cfg, src, s, st, i, t_ns, data, q.qsize(), chain_cls)
        s.stats(s.clock.now_ns(), q.qsize(), st["chain"])
        i += 1
        if progress:
            progress(i)
    return st["chain"], [messages.decode_interval(d) for d in st["intervals"]]


def _frame(cfg: OnlineConfig, src, s: _Session, st: dict, i: int, t_ns: int, data: bytes, waiting: int, chain_cls) -> None:  # noqa: PLR0913
    """Frame i: recorded, and through the chain (made at the first frame) unless `waiting`
    frames behind it are more than MAX_BEHIND."""
    s.w.write(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE, data, t_ns, sequence=i, publish_time=t_ns)
    if s.viewer is not None:
        s.viewer.publish(topics.CAMERA_IMAGE, topics.SCHEMA_IMAGE, data, t_ns)
    s.frames_in += 1
    s.frame_times.append(t_ns)
    if st["chain"] is None:
        img = messages.decode_image(data)
        if img is None:
            raise InputError(cfg.source, f"frame {i} does not decode")
        frames = LiveFrames(int(src.session.get("jpeg_quality") or DEFAULT_JPEG_QUALITY)) if cfg.frames else None
        chain = st["chain"] = chain_cls(img.shape[:2], src.fps, (0, *cfg.lags), cfg.fdd, src.session, quantiles(cfg.calibration, cfg.coverage), src.has_imu,
                                        st["hand"], frames)
        for t, a in st["early"]:
            chain.imu_sample(t, a)
    s.current = i
    skip = cfg.pace and waiting > MAX_BEHIND
    s.dropped += skip
    for o in st["chain"].skip(i, t_ns) if skip else st["chain"].frame(i, t_ns, data):
        s.write(o.topic, o.schema, o.data, o.log_time, o.sequence)
        if o.topic == topics.LIVE_FDD_INTERVALS:
            st["intervals"].append(o.data)
    s.processed += not skip
