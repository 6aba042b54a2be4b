"""Replay benchmark: the block's angle against the target for the policy and every
classical controller, on simulated operator trajectories the policy never saw (it trains on
synthetic targets, policy.py).

    .venv/bin/python benchmarks/bench_replay.py [--logs 10] [--seconds 10] [--seed-offset 30000]

Targets: the simulator's block angle (dettools.record.sim.simulate, the IMU's truth before its
noise) for --logs L2 sinusoids and --logs random-waypoint trajectories (L4), each in the
convention `det replay` reads (its median over the first second, replay.convention), the hand
started at the first angle (replay.start_at). Prints per controller and family: RMSE (deg, mean
and std over logs), the first second's RMSE, lag (ms, the cross-correlation peak), gain
(least-squares slope of the block's yaw on the lagged target), the palm's share of the block's
turn (wrist and mount), and drops; then the replay's speed as a multiple of real time on one core.

With --gt N: GT-Robot as a user runs it, `det replay LOG --target /imu/angle` (replay.run, the
shipped policy) on N recorded L2 and N L4 sim sessions of 5 s from --gt-seed: the block's yaw
against the IMU over each whole replay and over its first second, the mean and the worst log.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import publish  # this folder: writes results/<name>.md
from rich.console import Console
from rich.progress import track
from rich.table import Table

from dettools.models import shipped
from dettools.record.sim import SimConfig, simulate
from dettools.replay import convention, drive, palm_share
from dettools.replay.controllers import PI, FeedForward, Hold
from dettools.replay.hand import Hand, HandConfig
from dettools.replay.policy import PolicyController


def lag_gain(target: np.ndarray, yaw: np.ndarray, fps: float, max_lag_s: float = 0.5) -> tuple[float, float]:
    """(lag ms, gain): the shift k >= 0 that best lines yaw[t] up with target[t - k], and the
    slope of yaw on the shifted target (both centred)."""
    best = (np.inf, 0, 1.0)
    for k in range(int(max_lag_s * fps) + 1):
        x = target[: len(target) - k] - target[: len(target) - k].mean()
        y = yaw[k:] - yaw[k:].mean()
        g = float(np.dot(x, y) / max(np.dot(x, x), 1e-9))
        r = float(np.mean((y - g * x) ** 2))
        if r < best[0]:
            best = (r, k, g)
    return 1000.0 * best[1] / fps, best[2]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--seed-offset", type=int, default=30000)
    ap.add_argument("--policy", default=str(shipped("sim-policy")))
    ap.add_argument("--in-hand-policy", default=str(shipped("sim-policy-in-hand")))
    ap.add_argument("--gt", type=int, default=10, help="recorded sessions per speed replayed with det replay --target /imu/angle (0: none)")
    ap.add_argument("--gt-seed", type=int, default=52000)
    a = ap.parse_args()
    import torch

    torch.set_num_threads(1)  # "on one core": the policy's forward pass too
    families = {}
    for fam, speed in (("L2 sine", "L2"), ("random (L4)", "L4")):
        families[fam] = []
        for j in range(a.logs):
            cfg = SimConfig(speed=speed, seed=a.seed_offset + 100 * (speed == "L4") + j, seconds=a.seconds, width=64, height=64)
            _, _, tf, theta, *_ = simulate(cfg)
            families[fam].append(theta - convention(tf * 1e9, theta))  # in det replay's convention: the first second's median (tf in s)
    controllers = [("hold", Hold(), False), ("feed-forward", FeedForward(), False), ("pi", PI(), False)]
    if os.path.exists(a.policy):
        controllers.append(("policy", PolicyController(a.policy), False))
    if os.path.exists(a.in_hand_policy):
        controllers.append(("policy, in-hand (ablation)", PolicyController(a.in_hand_policy), True))
    hands = {False: Hand(HandConfig()), True: Hand(HandConfig(in_hand=True))}
    t = Table(title=f"Replay on {a.logs} + {a.logs} held-out sim trajectories of {a.seconds:g} s: the block's yaw against the target")
    for c in ("controller", "trajectories", "RMSE deg", "first second RMSE deg", "lag ms", "gain", "palm share", "dropped"):
        t.add_column(c, justify="left" if c in ("controller", "trajectories") else "right")
    steps, secs = 0, 0.0
    for name, ctrl, in_hand in controllers:
        for fam, targets in families.items():
            rm, first, lags, gains, shares, drops = [], [], [], [], [], 0
            for target in track(targets, description=f"{name}, {fam}", transient=True):
                t0 = time.perf_counter()
                res = drive(ctrl, hands[in_hand], target)
                secs += time.perf_counter() - t0
                steps += len(target)
                rm.append(float(np.sqrt(np.mean((res["yaw"] - target) ** 2))))
                first.append(float(np.sqrt(np.mean((res["yaw"][:30] - target[:30]) ** 2))))
                lag, g = lag_gain(target, res["yaw"], 30.0)
                lags.append(lag)
                gains.append(g)
                shares.append(palm_share(res["yaw"], res["palm"]))
                drops += res["dropped_at"] is not None
            t.add_row(name, fam, f"{np.mean(rm):.2f} ± {np.std(rm):.2f}", f"{np.mean(first):.2f} ± {np.std(first):.2f}", f"{np.mean(lags):.0f}", f"{np.mean(gains):.2f}",
                      f"{np.nanmean(shares):.2f}", f"{drops}/{len(targets)}")
    c = Console(width=140)
    c.print(t)
    speed = f"replay speed: {steps / secs:.0f} control steps/s on one core = {steps / secs / 30.0:.1f}x real time (30 FPS), over every run above"
    c.print(speed)
    notes = [speed]
    more = []
    if a.gt:
        g = gt_robot(a.gt, a.gt_seed)
        c.print(g)
        more.append((g.title, *publish.from_rich(g)))
    header, rows = publish.from_rich(t)
    policy = {r[1]: r[2] for r in rows if r[0] == "policy"}
    publish.write("replay", t.title, header, rows, notes=notes, more=more, headline=[
        (f"Replay, the shipped policy: RMSE of the block's yaw against the target, {a.logs} L2 sines / {a.logs} random trajectories",
         " / ".join(policy.get(f, "-") + " deg" for f in families)),
        ("Replay speed on one core, against real time", f"{steps / secs / 30.0:.1f}x")])


def gt_robot(n: int, seed: int) -> Table:
    """`det replay LOG --target /imu/angle` on n recorded 5 s sessions per speed (L2, L4):
    the block's yaw against the IMU at the frames, whole and over the first second."""
    import tempfile
    from pathlib import Path

    from dettools import topics
    from dettools.log import LogReader
    from dettools.record.sim import record_sim
    from dettools.replay import ReplayConfig
    from dettools.replay import run as replay

    t = Table(title=f"GT-Robot: det replay --target /imu/angle on {n} + {n} recorded 5 s sessions (seeds {seed}+), the shipped policy")
    for col in ("sessions", "RMSE deg, mean (worst log)", "first second RMSE deg, mean (worst log)", "dropped"):
        t.add_column(col)
    with tempfile.TemporaryDirectory() as d:
        for speed in ("L2", "L4"):
            whole, first, drops = [], [], 0
            for j in track(range(n), description=f"GT-Robot {speed}", transient=True):
                raw, out = Path(d) / "raw.mcap", Path(d) / "robot.mcap"
                record_sim(SimConfig(speed=speed, seed=seed + 100 * (speed == "L4") + j, seconds=5.0, width=160, height=160), raw, force=True)
                res = replay(raw, out, ReplayConfig(target=topics.IMU_ANGLE), force=True)
                with LogReader(out) as r:
                    ti, ai = r.angles(topics.IMU_ANGLE)[:2]
                    tr, ar = r.angles(topics.robot_angle(res["name"]))[:2]
                e = ar - np.interp(tr, ti, ai)
                whole.append(float(np.sqrt(np.mean(e**2))))
                first.append(float(np.sqrt(np.mean(e[tr <= tr[0] + 1e9] ** 2))))
                drops += res["dropped_at"] is not None
            t.add_row(f"{speed} ({'sine' if speed == 'L2' else 'random'})", f"{np.mean(whole):.2f} ({max(whole):.2f})",
                      f"{np.mean(first):.2f} ({max(first):.2f})", f"{drops}/{n}")
    return t


if __name__ == "__main__":
    main()
