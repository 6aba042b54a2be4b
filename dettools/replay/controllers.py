"""Controllers that turn the block to a target yaw: the classical baselines beside the learned
policy (policy.py). Each is an object with reset(hand) and act(hand, target_deg) -> ctrl (20,);
the target is the desired block yaw in degrees relative to the settled pose (hand.py).

- hold: the home pose, whatever the target (the floor any controller must beat);
- feed-forward: the wrist WRJ1 turned by the target (the block's yaw follows the palm's, one for
  one and opposite in sign: docs/replay.md), fingers at home;
- PI: the same wrist command plus a PI loop closed on the block's measured yaw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dettools.errors import check

WRIST_GAIN = -1.0  # block yaw (deg) per wrist WRJ1 (deg): WRJ1 turns the palm about world z, negatively


class Hold:
    name = "hold"

    def reset(self, hand) -> None:
        pass

    def act(self, hand, target: float) -> np.ndarray:
        return hand.home.copy()


class FeedForward:
    name = "feed-forward"

    def reset(self, hand) -> None:
        pass

    def act(self, hand, target: float) -> np.ndarray:
        c = hand.home.copy()
        c[hand.wrist] += np.radians(target / WRIST_GAIN)
        return c


@dataclass
class PI:
    """u = target + kp e + ki sum(e dt), e = target - yaw (deg), sent to the wrist as FeedForward
    sends the target. The integral stops growing while the wrist is at a limit (anti-windup)."""

    # gains chosen on synthetic targets, never on the benchmark's trajectories (docs/replay.md)
    kp: float = 1.0
    ki: float = 3.0  # 1/s
    name: str = "pi"

    def __post_init__(self):
        check(self.kp >= 0 and self.ki >= 0, "kp/ki", ">= 0", (self.kp, self.ki))

    def reset(self, hand) -> None:
        self._i = 0.0

    def act(self, hand, target: float) -> np.ndarray:
        e = target - hand.yaw
        u = target + self.kp * e + self.ki * (self._i + e / hand.cfg.fps)
        c = hand.home.copy()
        w = hand.home[hand.wrist] + np.radians(u / WRIST_GAIN)
        if hand.lo[hand.wrist] < w < hand.hi[hand.wrist]:
            self._i += e / hand.cfg.fps
        c[hand.wrist] = w
        return c


CLASSICAL = {"hold": Hold, "feed-forward": FeedForward, "pi": PI}
