"""The simulated Shadow Dexterous Hand holding a block (MuJoCo), as the replay and the policy's
training see it: the physics wrapper only; controllers (controllers.py) and the policy
(policy.py) are separate objects, as in dm_control's suite.

The MJCF, meshes and textures are gymnasium-robotics' hand/manipulate_block.xml scene, copied
into assets/ with its LICENSE.md (it must stay beside them). It is loaded with mujoco directly:
gymnasium-robotics' own environment code breaks on mujoco 4 (docs/replay.md).

One control step is one camera frame: the model's 2 ms timestep is set to 1 / (fps x substeps)
(1.96 ms at 30 fps and 17 substeps), so a replay's control ticks fall on the log's frame times.

Angles are degrees of yaw about the world's vertical axis, relative to the pose the block
settles in after reset, unwrapped (one continuous turn); yaw is counter-clockwise seen from
above, as the camera's angle is.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dettools.errors import check
from dettools.turns import wrap

ASSET = Path(__file__).parent / "assets" / "hand" / "manipulate_block.xml"
WRIST = "robot0:A_WRJ1"  # the wrist joint that turns the palm about the world vertical axis


@dataclass(frozen=True)
class HandConfig:
    fps: float = 30.0  # control rate = the log's frame rate
    substeps: int = 17  # physics steps per control step
    settle_s: float = 1.0  # after reset, the block settles this long at the home pose
    in_hand: bool = False  # ablation: the wrist held at home, only the fingers move the block
    drop_m: float = 0.03  # the block this far below its settled height counts as dropped

    def __post_init__(self):
        check(1.0 <= self.fps <= 1000.0, "fps", "in [1, 1000]", self.fps)
        check(1 <= self.substeps <= 200, "substeps", "in [1, 200]", self.substeps)
        check(self.settle_s >= 0, "settle_s", ">= 0", self.settle_s)
        check(self.drop_m > 0, "drop_m", "> 0 m", self.drop_m)


def quat_yaw(q: np.ndarray) -> float:
    """Yaw (deg) about the world z axis of a MuJoCo quaternion (w, x, y, z)."""
    w, x, y, z = q
    return float(np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))))


class Hand:
    """One simulated hand. reset() settles the block; step(ctrl) advances one control step."""

    def __init__(self, cfg: HandConfig | None = None):
        import mujoco

        self.cfg = cfg or HandConfig()
        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(ASSET))
        self.model.opt.timestep = 1.0 / (self.cfg.fps * self.cfg.substeps)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.lo, self.hi = m.actuator_ctrlrange[:, 0].copy(), m.actuator_ctrlrange[:, 1].copy()
        self.home = (self.lo + self.hi) / 2  # gymnasium-robotics' zero action
        self.wrist = m.actuator(WRIST).id
        self.actuators = [m.actuator(i).name for i in range(m.nu)]
        # the hand's joints (all hinges; the block's and the target marker's free joints excluded);
        # compare joint types as ints on both sides (pybind11 3 enums, docs/replay.md)
        self.joints = [m.joint(i).name for i in range(m.njnt) if int(m.jnt_type[i]) == int(mujoco.mjtJoint.mjJNT_HINGE)]
        self._jadr = np.array([m.joint(n).qposadr[0] for n in self.joints])
        self._jvadr = np.array([m.joint(n).dofadr[0] for n in self.joints])
        self._obj = m.joint("object:joint").qposadr[0]
        self._palm = m.body("robot0:palm").id
        self.bodies = [m.body(i).name for i in range(1, m.nbody) if m.body(i).name.startswith("robot0:") or m.body(i).name == "object"]
        self._body_ids = [m.body(b).id for b in self.bodies]
        self.reset()

    # --- state ------------------------------------------------------------------------------
    @property
    def n_actions(self) -> int:
        return self.model.nu

    def _raw_yaw(self) -> float:
        return quat_yaw(self.data.qpos[self._obj + 3 : self._obj + 7])

    def _raw_palm(self) -> float:
        return quat_yaw(self.data.xquat[self._palm])

    @property
    def block_height(self) -> float:
        return float(self.data.qpos[self._obj + 2])

    @property
    def dropped(self) -> bool:
        return self.block_height < self.z0 - self.cfg.drop_m

    def joint_positions(self) -> np.ndarray:
        """(24,) rad, in self.joints order."""
        return self.data.qpos[self._jadr].copy()

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self._jvadr].copy()

    # --- dynamics ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Home pose, block at its MJCF pose, settled for settle_s; yaw and palm yaw zeroed there."""
        self._mj.mj_resetData(self.model, self.data)
        self.data.ctrl[:] = self.home
        for _ in range(int(round(self.cfg.settle_s * self.cfg.fps * self.cfg.substeps))):
            self._mj.mj_step(self.model, self.data)
        self.z0 = self.block_height
        self._yaw0, self._palm0 = self._raw_yaw(), self._raw_palm()
        self.yaw = self.palm_yaw = 0.0  # deg, unwrapped, relative to the settled pose
        self._last_raw = (self._yaw0, self._palm0)
        self.ctrl = self.home.copy()
        self.t = 0.0

    def step(self, ctrl: np.ndarray) -> None:
        """Hold `ctrl` (20 actuator positions, clipped to their ranges; the wrist at home in
        in-hand mode) for one control step."""
        c = np.clip(np.asarray(ctrl, np.float64), self.lo, self.hi)
        if self.cfg.in_hand:
            c[self.wrist] = self.home[self.wrist]
        self.ctrl = c
        self.data.ctrl[:] = c
        for _ in range(self.cfg.substeps):
            self._mj.mj_step(self.model, self.data)
        ry, rp = self._raw_yaw(), self._raw_palm()
        self.yaw += wrap(ry - self._last_raw[0])
        self.palm_yaw += wrap(rp - self._last_raw[1])
        self._last_raw = (ry, rp)
        self.t += 1.0 / self.cfg.fps

    def poses(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(body name, position (3,) m, quaternion (w, x, y, z)) in the world, for every hand
        body and the block: what the replay writes as frame transforms."""
        return [(name, self.data.xpos[b].copy(), self.data.xquat[b].copy()) for name, b in zip(self.bodies, self._body_ids)]
