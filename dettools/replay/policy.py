"""The learned controller: a policy network (torch) trained by PPO (stable-baselines3) to turn
the block in the hand to a target yaw, and the controller that runs it at replay time.

The task (TrackEnv, a gymnasium environment on hand.Hand):
- observation (obs_dim = 5 + 24 + 24 + 20): target, error (target - yaw), yaw and palm yaw, each
  / 20 deg, and the target's change since the last step (deg / 2: lets the policy lead a moving
  target, which a PI loop cannot); the hand's 24 joint positions (rad) and velocities
  (rad/s / 10); the last action;
- action (20,) in [-1, 1]: every actuator, as an offset from the feed-forward pose
  (controllers.FeedForward: the wrist turned by the target, fingers home) of `action_scale`
  times half its range. A zero action is the feed-forward controller: the policy learns the
  residual (Johannink et al. 2019), which PPO finds in minutes where absolute actions take far
  longer (docs/replay.md);
- reward: -|error| / 10 deg - 0.1 |action - last action|^2 / 20, and -10 with the episode ended if
  the block drops;
- targets: the DET paper trains on discrete targets: piecewise constant, jumping at random
  (every 0.5-2 s, to levels in [-range, range] deg). Half the episodes are that; the other half
  are smooth random turns (a sum of sines, 0.1-0.8 Hz), since the replays follow smooth human
  motion. Episodes start with the hand at their first target and turn the mount by its share
  of each target (replay.start_at, replay.follow), as a replay does; the policy acts in the
  hand's frame and is rewarded on the block's yaw in the world.

Only the deterministic actor (the mean action) is shipped, as safetensors with its config and
the command that made it; SB3 is needed to train, not to replay.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dettools.errors import InputError, check
from dettools.replay.controllers import FeedForward
from dettools.replay.hand import Hand, HandConfig

DEG = 20.0  # angle scale of the observation


@dataclass(frozen=True)
class PolicyConfig:
    hidden: int = 128
    action_scale: float = 0.25  # of each actuator's half range, around the feed-forward pose
    episode_s: float = 10.0
    target_range_deg: float = 25.0
    smooth_share: float = 0.5  # episodes with smooth targets instead of piecewise constant
    in_hand: bool = False

    def __post_init__(self):
        check(8 <= self.hidden <= 1024, "hidden", "in [8, 1024]", self.hidden)
        check(0 < self.action_scale <= 2, "action_scale", "in (0, 2]", self.action_scale)
        check(self.episode_s > 0 and self.target_range_deg > 0, "episode_s/target_range_deg", "> 0", (self.episode_s, self.target_range_deg))
        check(0 <= self.smooth_share <= 1, "smooth_share", "in [0, 1]", self.smooth_share)


def observe(hand: Hand, target: float, rate: float, last_action: np.ndarray) -> np.ndarray:
    """(obs_dim,) float32: see the module docstring. rate: target - the last step's target, deg."""
    head = np.array([target / DEG, (target - hand.yaw) / DEG, hand.yaw / DEG, hand.palm_yaw / DEG, np.clip(rate / 2, -5, 5)])
    return np.concatenate([head, hand.joint_positions(), np.clip(hand.joint_velocities() / 10, -5, 5), last_action]).astype(np.float32)


def to_ctrl(hand: Hand, target: float, action: np.ndarray, scale: float) -> np.ndarray:
    half = (hand.hi - hand.lo) / 2
    return FeedForward().act(hand, target) + scale * np.clip(action, -1, 1) * half


def random_targets(rng: np.random.Generator, n: int, fps: float, cfg: PolicyConfig) -> np.ndarray:
    """(n,) deg in [-range, range]: piecewise constant (the paper's discrete targets) or smooth."""
    R = cfg.target_range_deg
    if rng.random() < cfg.smooth_share:
        t = np.arange(n) / fps
        y = np.zeros(n)
        for _ in range(3):
            f, ph = rng.uniform(0.1, 0.8), rng.uniform(0, 2 * np.pi)
            y += rng.uniform(0.2, 1.0) * np.sin(2 * np.pi * f * t + ph)
        return np.clip(y * R / max(1.0, np.abs(y).max()) * rng.uniform(0.3, 1.0), -R, R)
    out, i, v = np.zeros(n), 0, rng.uniform(-R, R)
    while i < n:
        d = max(1, int(rng.uniform(0.5, 2.0) * fps))
        out[i : i + d] = v
        i += d
        v = rng.uniform(-R, R)
    return out


def make_env(cfg: PolicyConfig, seed: int = 0):
    import gymnasium as gym

    from dettools.replay import mount_command, start_at

    class TrackEnv(gym.Env):
        def __init__(self):
            self.hand = Hand(HandConfig(in_hand=cfg.in_hand))
            self.n = int(round(cfg.episode_s * self.hand.cfg.fps))
            dim = observe(self.hand, 0.0, 0.0, np.zeros(self.hand.n_actions)).shape[0]
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
            self.action_space = gym.spaces.Box(-1.0, 1.0, (self.hand.n_actions,), np.float32)
            self.rng = np.random.default_rng(seed)

        def reset(self, *, seed=None, options=None):
            if seed is not None:
                self.rng = np.random.default_rng(seed)
            self.hand.reset()
            self.targets = random_targets(self.rng, self.n + 1, self.hand.cfg.fps, cfg)
            start_at(self.hand, float(self.targets[0]))  # as a replay starts
            self.k = 0
            self.last = np.zeros(self.hand.n_actions)
            self.seen = self._local(0)
            return observe(self.hand, self.seen, 0.0, self.last), {}

        def _local(self, k: int) -> float:
            """Target k in the hand's frame, as the replay's follow() hands it to the controller."""
            return float(self.targets[k]) - self.hand.mount_yaw

        def step(self, action):
            a = np.clip(np.asarray(action, np.float64), -1, 1)
            target = float(self.targets[self.k])
            # the replay's step (follow): the mount by its share, the action in the hand's frame
            self.hand.step(to_ctrl(self.hand, self.seen, a, cfg.action_scale), mount_command(self.hand, target))
            err = abs(target - self.hand.world_yaw)
            reward = -err / 10.0 - 0.1 * float(np.sum((a - self.last) ** 2)) / 20.0
            self.last = a
            self.k += 1
            dropped = self.hand.dropped
            if dropped:
                reward -= 10.0
            seen = self._local(self.k)
            obs = observe(self.hand, seen, seen - self.seen, self.last)
            self.seen = seen
            return obs, reward, dropped, self.k >= self.n, {"error_deg": err}

    return TrackEnv()


class Actor(nn.Module):
    """The deterministic actor: SB3's MlpPolicy pi network (two tanh layers) and its action head."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh())
        self.head = nn.Linear(hidden, act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:  # (B, obs_dim) -> (B, act_dim)
        return self.head(self.net(obs))


def save_actor(actor: Actor, cfg: PolicyConfig, path: Path, extra: dict) -> None:
    from safetensors.torch import save_file

    meta = {"dettools.policy": json.dumps(asdict(cfg)), "dettools.extra": json.dumps(extra),
            "dettools.shape": json.dumps([actor.net[0].in_features, actor.head.out_features])}
    tmp = path.with_name(path.name + ".tmp")
    save_file({k: v.detach().contiguous() for k, v in actor.state_dict().items()}, str(tmp), metadata=meta)
    tmp.replace(path)


def load_actor(path: str | Path) -> tuple[Actor, PolicyConfig, dict]:
    from dettools.models import load_weights, read_safetensors

    meta, tensors = read_safetensors(path)
    if "dettools.policy" not in meta:
        raise InputError(path, "not a dettools policy (no dettools.policy metadata)")
    try:
        cfg = PolicyConfig(**json.loads(meta["dettools.policy"]))
        obs_dim, act_dim = json.loads(meta["dettools.shape"])
    except (TypeError, ValueError, KeyError) as e:
        raise InputError(path, f"bad policy config ({str(e)[:80]})") from None
    actor = Actor(obs_dim, act_dim, cfg.hidden)
    load_weights(path, actor, tensors)
    actor.eval()
    return actor, cfg, json.loads(meta.get("dettools.extra", "{}"))


class PolicyController:
    """Runs a shipped actor: act(hand, target) -> ctrl, as the classical controllers do."""

    name = "policy"

    def __init__(self, path: str | Path):
        self.actor, self.cfg, self.meta = load_actor(path)
        self.path = str(path)

    def reset(self, hand: Hand) -> None:
        n_in = self.actor.net[0].in_features
        got = observe(hand, 0.0, 0.0, np.zeros(hand.n_actions)).shape[0]
        if got != n_in or self.actor.head.out_features != hand.n_actions:
            raise InputError(self.path, f"expects {n_in} observations and {self.actor.head.out_features} actions; this hand has {got} and {hand.n_actions}")
        if self.cfg.in_hand != hand.cfg.in_hand:
            raise InputError(self.path, f"was trained with in_hand={self.cfg.in_hand}, the replay has in_hand={hand.cfg.in_hand}")
        self.last = np.zeros(hand.n_actions)
        self.last_target = None

    def act(self, hand: Hand, target: float) -> np.ndarray:
        rate = 0.0 if self.last_target is None else target - self.last_target
        self.last_target = target
        with torch.no_grad():
            a = self.actor(torch.from_numpy(observe(hand, target, rate, self.last))[None])[0].numpy().astype(np.float64)
        a = np.clip(a, -1, 1)
        self.last = a
        return to_ctrl(hand, target, a, self.cfg.action_scale)


def train_policy(out: Path, cfg: PolicyConfig, timesteps: int, seed: int = 0, envs: int = 2, command: str = "", progress=None) -> dict:
    """PPO (stable-baselines3) for `timesteps` environment steps over `envs` processes; writes
    the actor to `out` (safetensors). progress(done, total)."""
    import time

    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    torch.manual_seed(seed)
    fns = [lambda k=k: make_env(cfg, seed + k) for k in range(envs)]
    venv = SubprocVecEnv(fns) if envs > 1 else DummyVecEnv(fns)

    class Bar(BaseCallback):
        def _on_step(self) -> bool:
            if progress:
                progress(self.num_timesteps, timesteps)
            return True

    t0 = time.time()
    try:
        n_steps = int(min(1024, max(32, timesteps // envs)))  # rollout length per env (small runs: tests)
        model = PPO("MlpPolicy", venv, seed=seed, n_steps=n_steps, batch_size=min(256, n_steps * envs), learning_rate=3e-4, gamma=0.95, ent_coef=0.0,
                    policy_kwargs={"net_arch": {"pi": [cfg.hidden, cfg.hidden], "vf": [cfg.hidden, cfg.hidden]}, "log_std_init": -1.0},
                    device="cpu", verbose=0)
        model.learn(total_timesteps=timesteps, callback=Bar())
    finally:
        venv.close()
    pol = model.policy
    obs_dim, act_dim = pol.observation_space.shape[0], pol.action_space.shape[0]
    actor = Actor(obs_dim, act_dim, cfg.hidden)
    pi = pol.mlp_extractor.policy_net  # Sequential(Linear, Tanh, Linear, Tanh)
    actor.net[0].load_state_dict(pi[0].state_dict())
    actor.net[2].load_state_dict(pi[2].state_dict())
    actor.head.load_state_dict(pol.action_net.state_dict())
    meta = {"command": command, "timesteps": timesteps, "seed": seed, "envs": envs, "seconds": round(time.time() - t0, 1), "algorithm": "PPO (stable-baselines3)"}
    save_actor(actor, cfg, out, meta)
    return meta
