"""The hand following /live/angle as it comes (`det live --replay`): the MuJoCo Shadow Hand of
replay/hand.py under the shipped policy (or a controller of replay/controllers.py), one control
step per frame, writing /robot/live/angle, state, tf and scene in the offline replay's schemas.

Each step is the offline replay's (replay.follow: the mount turns by its share of the target,
the controller acts in the hand's frame). The offset is the running median of the targets so
far, from the first OFFSET_FRAMES frames on (the first second; until then the hand holds its
settled pose), where the offline replay takes the first second's median (replay.convention): a
live session has no first angle to start the hand at before its first frame."""

from __future__ import annotations

import json

import numpy as np

from dettools import topics
from dettools.live.chain import Out
from dettools.log import messages
from dettools.replay import ReplayConfig, follow, make_controller

OFFSET_FRAMES = 30


class LiveHand:
    def __init__(self, fps: float, cfg: ReplayConfig | None = None):
        from dettools.replay.hand import Hand, HandConfig
        from dettools.replay.visuals import body_shapes

        cfg = cfg or ReplayConfig()
        self.controller = make_controller(cfg)
        self.hand = Hand(HandConfig(fps=float(fps), in_hand=cfg.in_hand))
        self.hand.reset()
        self.controller.reset(self.hand)
        self.name = topics.LIVE_REPLAY
        self.shapes = [(self.frame_id(b), s) for b, s in body_shapes(self.hand.model, self.hand.bodies)]
        self.first: list[float] = []  # every target so far (a float a frame)
        self.offset: float | None = None
        self.steps = 0
        self.errors: list[float] = []

    def frame_id(self, body: str) -> str:
        return f"{self.name}/{body}"

    def state_metadata(self) -> dict:
        """The state channel's metadata: the joint names, as the offline replay declares them."""
        return {"joints": json.dumps(self.hand.joints)}

    def step(self, i: int, t_ns: int, target: float) -> list[Out]:
        """One control step towards `target` (deg, absolute) at frame i: the messages it adds."""
        h, name = self.hand, self.name
        self.first.append(target)
        if len(self.first) >= OFFSET_FRAMES:
            self.offset = float(np.median(self.first))
        rel = 0.0 if self.offset is None else target - self.offset
        follow(self.controller, h, rel)
        block = h.world_yaw + (self.offset if self.offset is not None else float(np.median(self.first)))
        if self.offset is not None:
            self.errors.append(h.world_yaw - rel)
        out = []
        if self.steps == 0:
            out.append(Out(topics.robot_scene(name), topics.SCHEMA_SCENE_UPDATE, messages.encode_scene(t_ns, self.shapes), t_ns))
        self.steps += 1
        out.append(Out(topics.robot_angle(name), topics.SCHEMA_ANGLE, messages.Angle(t_ns, block, frame=i).encode(), t_ns, i))
        state = messages.RobotState(t_ns, i, target, block, h.world_palm_yaw, h.dropped, tuple(h.joint_positions()))
        out.append(Out(topics.robot_state(name), topics.SCHEMA_ROBOT_STATE, state.encode(), t_ns, i))
        tf = messages.encode_transforms(t_ns, topics.WORLD_FRAME_ID, [(self.frame_id(b), pos, q) for b, pos, q in h.poses()])
        out.append(Out(topics.robot_tf(name), topics.SCHEMA_TRANSFORMS, tf, t_ns, i))
        return out
