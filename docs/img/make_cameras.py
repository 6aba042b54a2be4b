"""Regenerates docs/img/cameras.png: one sim session (seed 3, L3) under the ideal camera and the
realistic one (each pair of rows: ideal above, realistic below), clean and with each anomaly
kind at the middle of its interval, made by the injector's own effects (inject.effect; frozen:
the frame before the interval).

    .venv/bin/python docs/img/make_cameras.py
"""

from __future__ import annotations

import cv2
import numpy as np

from dettools import inject, registry
from dettools.record.sim import SimConfig, _camera, _simulate

S, E, W, H, COLS = 60, 90, 320, 180, 7  # the paper's 1 s interval; a tile's size, tiles per row


def frames(camera: str) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """Frames 0..E of the session under `camera`, and its background plate."""
    cfg = SimConfig(speed="L3", seed=3, camera=camera)
    scene, _, tf, theta_f, sway, flicker, _, _, t_sim, theta, lifted = _simulate(cfg)
    shoot = _camera(cfg, cfg.camera_config, scene, (tf, theta_f, sway, flicker, t_sim, theta, lifted))
    got = {i: shoot(i) for i in range(E)}  # in order: the realistic camera's exposure carries over
    return got, shoot.plate()


def tiles(camera: str) -> list[np.ndarray]:
    got, plate = frames(camera)
    mid = (S + E) // 2
    tiles = [("clean", got[mid])]
    for kind in (k for k in registry.INJECT_KINDS if k != "dropped"):  # dropped frames have no picture
        cfg = inject.InjectConfig(kind=kind, start_frame=S, end_frame=E, seed=3)
        first = got[S - 1] if kind == "frozen" else got[S]
        fx = inject.effect(cfg, got[mid].shape[:2], np.random.default_rng(3), plate, first)
        tiles.append((kind, fx(got[mid].copy(), (mid - S + 0.5) / (E - S))))
    out = []
    for name, img in tiles:
        t = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
        cv2.rectangle(t, (0, 0), (W, 24), (0, 0, 0), -1)
        cv2.putText(t, f"{camera}: {name}", (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        out.append(t)
    return out


if __name__ == "__main__":
    ideal, real = tiles("ideal"), tiles("realistic")
    pad = (-len(ideal)) % COLS
    ideal, real = ideal + [np.zeros_like(ideal[0])] * pad, real + [np.zeros_like(real[0])] * pad
    rows = []
    for k in range(0, len(ideal), COLS):
        rows += [np.hstack(ideal[k : k + COLS]), np.hstack(real[k : k + COLS])]
    cv2.imwrite("docs/img/cameras.png", np.vstack(rows))
