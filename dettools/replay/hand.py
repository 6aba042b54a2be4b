"""The simulated Shadow Dexterous Hand holding a block (MuJoCo), as the replay and the policy's
training see it: the physics wrapper only; controllers (controllers.py) and the policy
(policy.py) are separate objects, as in dm_control's suite.

The MJCF, meshes and textures are gymnasium-robotics' hand/manipulate_block.xml scene, copied
into assets/ with its LICENSE.md (it must stay beside them). It is loaded with mujoco directly:
gymnasium-robotics' own environment code breaks on mujoco 4 (docs/replay.md).

One control step is one camera frame: the model's 2 ms timestep is set to 1 / (fps x substeps)
(1.96 ms at 30 fps and 17 substeps), so a replay's control ticks fall on the log's frame times.

The hand is on a mount (HandConfig.mount, on by default): a hinge added to the MJCF's fixed
"robot0:hand mount" body (mujoco.MjSpec; the Shadow Hand's own joints and limits as its MJCF has
them), about the world's vertical axis through the block's settled place, as an arm's last joint
would turn the hand, with a stiff position servo (MOUNT_KP) over +-MOUNT_RANGE_DEG. The wrist
turns the block from about -11 to +17 deg; the mount turns the whole hand further.

Angles are degrees of yaw about the world's vertical axis, relative to the pose the block
settles in after reset, unwrapped (one continuous turn); yaw is counter-clockwise seen from
above, as the camera's angle is. `yaw` and `palm_yaw` are in the hand's frame (the mount's turn
taken out: what the controllers close their loops on); `world_yaw` is the block's in the world.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dettools.errors import check
from dettools.turns import wrap

ASSET = Path(__file__).parent / "assets" / "hand" / "manipulate_block.xml"
WRIST = "robot0:A_WRJ1"  # the wrist joint that turns the palm about the world vertical axis
MOUNT, MOUNT_ACTUATOR = "dettools:mount", "dettools:A_mount"
MOUNT_BODY = "robot0:hand mount"  # the MJCF's fixed body that carries the forearm
# the mount's axis and pivot in MOUNT_BODY's frame: the world's vertical (that frame's -y) through
# the block's settled place (so the block turns where it sits rather than swinging round)
MOUNT_AXIS, MOUNT_PIVOT = (0.0, -1.0, 0.0), (-0.0099, 0.0, 0.3719)
MOUNT_RANGE_DEG = 90.0
MOUNT_KP, MOUNT_DAMPING, MOUNT_ARMATURE = 2000.0, 60.0, 0.1  # N m / rad, N m s / rad, kg m^2: an arm's stiff servo


@dataclass(frozen=True)
class HandConfig:
    fps: float = 30.0  # control rate = the log's frame rate
    substeps: int = 17  # physics steps per control step
    settle_s: float = 1.0  # after reset, the block settles this long at the home pose
    in_hand: bool = False  # ablation: the wrist (and the mount) held at home, only the fingers move the block
    mount: bool = True  # the hand on its turning mount (False: fixed, as the MJCF ships it)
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
        self.model = _model(self.cfg.mount)
        self.model.opt.timestep = 1.0 / (self.cfg.fps * self.cfg.substeps)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.nu = m.nu - int(self.cfg.mount)  # the hand's own actuators (the mount's is the last)
        self.lo, self.hi = m.actuator_ctrlrange[: self.nu, 0].copy(), m.actuator_ctrlrange[: self.nu, 1].copy()
        self.home = (self.lo + self.hi) / 2  # gymnasium-robotics' zero action
        self.wrist = m.actuator(WRIST).id
        self.actuators = [m.actuator(i).name for i in range(self.nu)]
        self._mount = m.joint(MOUNT).qposadr[0] if self.cfg.mount else None
        # the hand's joints (all hinges but the mount's; the block's and the target marker's free
        # joints excluded); compare joint types as ints on both sides (pybind11 3 enums, docs/replay.md)
        self.joints = [m.joint(i).name for i in range(m.njnt) if int(m.jnt_type[i]) == int(mujoco.mjtJoint.mjJNT_HINGE) and m.joint(i).name != MOUNT]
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
        return self.nu

    @property
    def mount_yaw(self) -> float:
        """The mount's turn (deg; 0 without a mount): the hand's frame against the world's."""
        return 0.0 if self._mount is None else float(np.degrees(self.data.qpos[self._mount]))

    @property
    def world_yaw(self) -> float:
        """The block's yaw in the world (deg, relative to its settled pose): what the replay scores."""
        return self._world

    @property
    def world_palm_yaw(self) -> float:
        """The palm's yaw in the world (deg, relative to its settled pose): the wrist's and the mount's turn."""
        return self._palm_world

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
        self.data.ctrl[:] = 0.0  # the mount at 0
        self.data.ctrl[: self.nu] = self.home
        for _ in range(int(round(self.cfg.settle_s * self.cfg.fps * self.cfg.substeps))):
            self._mj.mj_step(self.model, self.data)
        self.z0 = self.block_height
        self._yaw0, self._palm0 = self._raw_yaw(), self._raw_palm()
        self._world = self._palm_world = 0.0  # deg, unwrapped, relative to the settled pose, in the world
        self.yaw = self.palm_yaw = 0.0  # the same in the hand's frame
        self._last_raw = (self._yaw0, self._palm0)
        self.ctrl = self.home.copy()
        self.t = 0.0

    def step(self, ctrl: np.ndarray, mount_deg: float = 0.0) -> None:
        """Hold `ctrl` (the hand's 20 actuator positions, clipped to their ranges; the wrist at
        home in in-hand mode) and the mount at `mount_deg` (clipped to its range; 0 in in-hand
        mode) for one control step."""
        c = np.clip(np.asarray(ctrl, np.float64), self.lo, self.hi)
        if self.cfg.in_hand:
            c[self.wrist] = self.home[self.wrist]
            mount_deg = 0.0
        self.ctrl = c
        self.data.ctrl[: self.nu] = c
        if self._mount is not None:
            self.data.ctrl[self.nu] = np.radians(np.clip(mount_deg, -MOUNT_RANGE_DEG, MOUNT_RANGE_DEG))
        for _ in range(self.cfg.substeps):
            self._mj.mj_step(self.model, self.data)
        ry, rp = self._raw_yaw(), self._raw_palm()
        self._world += wrap(ry - self._last_raw[0])
        self._palm_world += wrap(rp - self._last_raw[1])
        self._last_raw = (ry, rp)
        self.yaw, self.palm_yaw = self._world - self.mount_yaw, self._palm_world - self.mount_yaw
        self.t += 1.0 / self.cfg.fps

    def poses(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(body name, position (3,) m, quaternion (w, x, y, z)) in the world, for every hand
        body and the block: what the replay writes as frame transforms."""
        return [(name, self.data.xpos[b].copy(), self.data.xquat[b].copy()) for name, b in zip(self.bodies, self._body_ids)]


def _model(mount: bool):
    """The MJCF scene compiled, with the mount's hinge and servo added to MOUNT_BODY (mount)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(ASSET))
    if mount:
        r = np.radians(MOUNT_RANGE_DEG)
        j = spec.body(MOUNT_BODY).add_joint(name=MOUNT, type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(MOUNT_AXIS), pos=list(MOUNT_PIVOT),
                                            range=[-r, r], damping=MOUNT_DAMPING, armature=MOUNT_ARMATURE)
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        a = spec.add_actuator(name=MOUNT_ACTUATOR, target=MOUNT, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=MOUNT_KP)
        a.ctrlrange, a.ctrllimited = [-r, r], mujoco.mjtLimited.mjLIMITED_TRUE
    return spec.compile()
