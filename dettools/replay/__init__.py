"""Stage 6, replay: a simulated Shadow Hand (hand.py) turns a block to follow an angle stream of
the log (the IMU, or any /angle/<method>), driven by a controller: the learned policy
(policy.py) or a classical baseline (controllers.py).

One control step per camera frame, at the frame's log time (hand.py sets the physics step so).
The target at a frame is the angle topic interpolated at its time (an IMU at 100 Hz, a method's
angle at the frame times). The block's settled pose stands for the target's median over its
first second (OFFSET_S: causal, so a live replay reads it the same way), and the hand starts at
the target's first angle (start_at), so there is no catching up. Each step (follow) turns the
mount by its share of the target (mount_share: the wrist keeps the first few degrees, the mount
turns the rest) and the controller closes its loop in the hand's frame on what the mount has
not turned (docs/replay.md).

Writes, for the target <name> (topics.replay_name):
- /robot/<name>/angle  dettools.Angle, the block's yaw in the target's convention;
- /robot/<name>/state  dettools.RobotState, target, block and palm yaw, dropped, joint positions;
- /robot/<name>/tf     foxglove.FrameTransforms, world -> <name>/<body> for the hand and block;
- /robot/<name>/scene  foxglove.SceneUpdate, once at the first frame: each body's visual geometry
  (visuals.py), frame-locked to its <name>/<body> frame, so the 3D panel draws the hand moving.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dettools import topics
from dettools.errors import InputError, check
from dettools.log import messages
from dettools.log.passes import Pass
from dettools.log.reader import LogReader
from dettools.models import shipped
from dettools.registry import CONTROLLERS

DEFAULT_POLICY = shipped("sim-policy")
OFFSET_S = 1.0  # the target's convention: its median over this first stretch of the replay
WRIST_SHARE_DEG = 8.0  # the wrist's share of a target: W tanh(target / W) (its reach is about -11 to +17 deg)
START_S, HOLD_S = 1.0, 0.5  # before the first step: the hand ramped to the first target, then held there


def mount_share(target: float) -> float:
    """The mount's share of a target (deg): target - W tanh(target / W), W = WRIST_SHARE_DEG, so
    the wrist turns a small target alone and the mount takes what is beyond its reach, smoothly."""
    return float(target - WRIST_SHARE_DEG * np.tanh(target / WRIST_SHARE_DEG))


def mount_command(hand, target: float) -> float:
    """The mount's command (deg) for `target`: mount_share, or 0 in-hand and without a mount."""
    return mount_share(target) if hand.cfg.mount and not hand.cfg.in_hand else 0.0


def follow(controller, hand, target: float) -> None:
    """One control step towards `target` (deg, the block's yaw in the world relative to its
    settled pose): the mount turned by mount_command, and `controller` acting in the hand's frame
    on what the mount has not yet turned (the target less the mount's actual turn), so the wrist
    and fingers also take up the mount's lag. In-hand (or without a mount): the controller alone."""
    hand.step(controller.act(hand, target - hand.mount_yaw), mount_command(hand, target))


def start_at(hand, target: float) -> None:
    """The hand brought to `target` before a replay's first step: the mount and the wrist (the
    feed-forward controller) ramped there over START_S and held HOLD_S, the block settling in
    the palm as it turns."""
    from dettools.replay.controllers import FeedForward

    ff, n = FeedForward(), max(1, int(round(START_S * hand.cfg.fps)))
    for k in range(n + int(round(HOLD_S * hand.cfg.fps))):
        follow(ff, hand, min(1.0, (k + 1) / n) * target)


def convention(times: np.ndarray, target: np.ndarray) -> float:
    """The target's value at the hand's settled pose: its median over the first OFFSET_S of the replay."""
    first = times <= times[0] + OFFSET_S * 1e9
    return float(np.median(target[first]))


@dataclass(frozen=True)
class ReplayConfig:
    target: str = topics.IMU_ANGLE  # the angle topic to follow
    controller: str = "policy"
    policy: str | None = None  # a policy file (default: the shipped one)
    in_hand: bool = False  # ablation: wrist held, fingers only

    def __post_init__(self):
        check(self.target.startswith("/"), "target", "an angle topic such as /imu/angle or /angle/diffusion", self.target)
        check(self.controller in CONTROLLERS, "controller", f"one of {', '.join(CONTROLLERS)}", self.controller)


def make_controller(cfg: ReplayConfig):
    from dettools.replay.controllers import CLASSICAL
    from dettools.replay.policy import PolicyController

    if cfg.controller == "policy":
        path = Path(cfg.policy) if cfg.policy else DEFAULT_POLICY
        if cfg.in_hand and not cfg.policy:
            path = shipped("sim-policy-in-hand")
        return PolicyController(path)
    return CLASSICAL[cfg.controller]()


class Stepper:
    """One replay, a control step at a time: the same steps as drive(), for a caller that writes
    each step as it goes (replay: memory does not grow with the log's length)."""

    def __init__(self, controller, hand, targets: np.ndarray):
        hand.reset()
        start_at(hand, float(targets[0]))
        controller.reset(hand)
        self.controller, self.hand, self.targets = controller, hand, targets
        n = len(targets)
        self.yaw, self.palm = np.empty(n), np.empty(n)  # (n,) deg in the world, relative to the settled pose
        self.dropped_at = None

    def step(self, k: int) -> None:
        h = self.hand
        follow(self.controller, h, float(self.targets[k]))
        self.yaw[k], self.palm[k] = h.world_yaw, h.world_palm_yaw
        if self.dropped_at is None and h.dropped:
            self.dropped_at = k

    def result(self) -> dict:
        return {"yaw": self.yaw, "palm": self.palm, "dropped_at": self.dropped_at}


def drive(controller, hand, targets: np.ndarray, on_step=None) -> dict:
    """Drive `hand` along `targets` (n,) deg relative to its settled pose, from the first
    (start_at); per-step arrays of the run."""
    sim = Stepper(controller, hand, targets)
    for k in range(len(targets)):
        sim.step(k)
        if on_step:
            on_step(k, hand)
    return sim.result()


def palm_share(yaw: np.ndarray, palm: np.ndarray) -> float:
    """How much of the block's turn the palm made: the least-squares share of the block's yaw
    explained by the palm's, sum(palm * yaw) / sum(yaw^2), both centred (1: all wrist; 0: all fingers)."""
    y = yaw - yaw.mean()
    p = palm - palm.mean()
    den = float(np.sum(y * y))
    return float(np.sum(p * y) / den) if den > 0 else float("nan")


def _targets(r: LogReader, target: str) -> tuple[np.ndarray, np.ndarray]:
    """(frame times ns, the target angle at each frame, deg): the angle topic interpolated."""
    times = r.frame_times()
    ta, aa = r.angles(target)
    ok = np.isfinite(aa)
    if ok.sum() < 2 or len(times) < 2:
        raise InputError(r.path, f"{target} has {int(ok.sum())} finite samples: at least 2 are needed to replay")
    return times, np.interp(times, ta[ok], aa[ok])


def run(src: str | Path, dest: str | Path, cfg: ReplayConfig = ReplayConfig(), *, force: bool = False, progress=None) -> dict:
    """Write `dest`: `src` plus the replay's channels (module docstring)."""
    from dettools.replay.hand import Hand, HandConfig
    from dettools.replay.visuals import body_shapes

    controller = make_controller(cfg)
    name = topics.replay_name(cfg.target)
    adds = [topics.robot_angle(name), topics.robot_state(name), topics.robot_tf(name), topics.robot_scene(name)]
    with LogReader(src) as r:
        if cfg.target not in r.channels():  # before Pass's checks: this message lists what there is
            raise InputError(src, f"no {cfg.target} to replay (has: {', '.join(t for t in sorted(r.channels()) if 'angle' in t) or 'no angle topic'})")
    with Pass(src, dest, "det replay", adds=adds, reads={topics.CAMERA_IMAGE: topics.SCHEMA_IMAGE}, force=force) as p:
        times, target_abs = _targets(p.reader, cfg.target)
        fps = LogReader.frame_rate(times)
        offset = convention(times, target_abs)  # the settled pose stands for the target's first second
        hand = Hand(HandConfig(fps=float(fps), in_hand=cfg.in_hand))
        sim = Stepper(controller, hand, target_abs - offset)  # stepped as each frame is copied: nothing kept per frame but 2 floats

        def frame(body: str) -> str:  # a body's frame id, the same in the transforms and the scene
            return f"{name}/{body}"

        shapes = [(frame(b), s) for b, s in body_shapes(hand.model, hand.bodies)]
        params = {"target": cfg.target, "controller": cfg.controller, "policy": getattr(controller, "path", None), "in_hand": cfg.in_hand,
                  "fps": round(fps, 3), "substeps": hand.cfg.substeps, "offset_deg": round(offset, 4), "offset_s": OFFSET_S,
                  "mount": hand.cfg.mount, "wrist_share_deg": WRIST_SHARE_DEG, "asset": "gymnasium-robotics hand/manipulate_block.xml, on a turning mount"}
        models = [controller.path] if hasattr(controller, "path") else []
        with p.writer(params, models=models, extra_bytes=4000 * len(times)) as w:
            def on_frame(i, msg):
                t = msg.log_time
                sim.step(i)
                if i == 0:  # frame-locked entities without a lifetime: one message draws the whole replay
                    w.write(topics.robot_scene(name), topics.SCHEMA_SCENE_UPDATE, messages.encode_scene(t, shapes), t)
                block = sim.yaw[i] + offset
                w.write_angle(topics.robot_angle(name), messages.Angle(t, block, frame=i))
                w.write(topics.robot_state(name), topics.SCHEMA_ROBOT_STATE,
                        messages.RobotState(t, i, target_abs[i], block, sim.palm[i], hand.dropped, tuple(hand.joint_positions())).encode(), t, sequence=i)
                w.write(topics.robot_tf(name), topics.SCHEMA_TRANSFORMS,
                        messages.encode_transforms(t, topics.WORLD_FRAME_ID, [(frame(b), pos, q) for b, pos, q in hand.poses()]), t, sequence=i)
                if progress:
                    progress(i + 1, len(times))

            w.declare(topics.robot_state(name), topics.SCHEMA_ROBOT_STATE, {**w.provenance, "joints": json.dumps(hand.joints)})
            w.copy_forward(p.reader, on_frame, frame_topic=topics.CAMERA_IMAGE)
    res = sim.result()
    err = res["yaw"] - (target_abs - offset)
    first = times <= times[0] + 1e9  # the replay's first second, where a late start would show
    return {"target": cfg.target, "name": name, "controller": cfg.controller, "frames": len(times), "rmse_deg": float(np.sqrt(np.mean(err**2))),
            "first_second_rmse_deg": float(np.sqrt(np.mean(err[first] ** 2))), "dropped_at": res["dropped_at"],
            "palm_share": palm_share(res["yaw"], res["palm"]), "fps": fps}
