"""Offline study of `--method auto`'s choice rule on bench_bands.py's saved rows (no repair run).

    .venv/bin/python benchmarks/bands_rules.py logs/bench/bands-36000b/results.json

Per evidence mode, the geometric-mean RMSE over the injected interval (against the IMU) of:
the oracle (the best candidate per log, with hindsight), the GP, auto as the pass chose, and
rules that could replace it, each from the same stretch errors the pass scored: the single
candidate of least stretch RMSE; the mean of the k best; the candidates weighted by
1/MSE^(p/2) (p = 2: Bates-Granger forecast combination); and a choice among the singles and
those blends by leave-one-stretch-out error. An interval with no stretch ranks by the shipped
reference's RMSE. Ratios are against the oracle (o) and the GP (g), pooled and split by whether
the interval had stretches. docs/bands.md reports what this found.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from dettools import registry
from dettools.repair.bands.calibrate import REFERENCE

C = list(registry.AUTO_CANDIDATES)


def gm(xs) -> float:
    return float(np.exp(np.mean(np.log(np.maximum(xs, 1e-6)))))


def mse(errs) -> float:
    """Pooled MSE of a list of per-stretch error lists."""
    return float(np.nanmean(np.concatenate([np.asarray(e, float) for e in errs]) ** 2))


def rules(r: dict, mode: str, ref: dict) -> dict:
    truth = np.asarray(r["truth"])
    F = {m: np.asarray(r[f"fills-{mode}"][m]) for m in C}
    S = r[f"stretches-{mode}"]
    K = len(S.get("gp", []))

    def rm(f):
        return float(np.sqrt(np.mean((f - truth) ** 2)))

    w_mse = {m: mse(S[m]) for m in C} if K else {m: ref[mode][m] ** 2 for m in C}
    order = sorted(C, key=w_mse.get)
    out = {"oracle": min(rm(F[m]) for m in C), "gp": rm(F["gp"]), "pass": r[f"auto-{mode}"]["rmse"], "single": rm(F[order[0]])}
    for k in (2, 3):
        out[f"top{k}"] = rm(np.mean([F[m] for m in order[:k]], 0))
    blends = {}
    for p in (2, 4):
        w = np.array([1 / w_mse[m] ** (p / 2) for m in C])
        blends[p] = sum(wi * F[m] for wi, m in zip(w / w.sum(), C))
        out[f"inv^{p}"] = rm(blends[p])
    if K >= 2:  # singles or blends, chosen by leave-one-stretch-out error

        def held(rule, k):
            o = {m: mse([S[m][j] for j in range(K) if j != k]) for m in C}
            ms = sorted(C, key=o.get)
            w = {"top2": [0.5, 0.5], "top3": [1 / 3] * 3}.get(rule)
            if w is None:
                ms, w = C, np.array([1 / o[m] for m in C])
                w = w / w.sum()
            return sum(wi * np.asarray(S[m][k], float) for wi, m in zip(w, ms))

        score = dict(w_mse)
        for rule in ("top2", "top3", "inv"):
            score[rule] = float(np.nanmean(np.concatenate([held(rule, k) for k in range(K)]) ** 2))
        fills = {**F, "top2": np.mean([F[m] for m in order[:2]], 0), "top3": np.mean([F[m] for m in order[:3]], 0), "inv": blends[2]}
        out["loo-choice"] = rm(fills[min(score, key=score.get)])
    else:
        out["loo-choice"] = out["inv^2"]
    return out


def main() -> None:
    rows = json.loads(Path(sys.argv[1]).read_text())
    ref = json.loads(REFERENCE.read_text())["rmse"]
    for mode in registry.EVIDENCE:
        got = [(rules(r, mode, ref), len(r[f"stretches-{mode}"].get("gp", []))) for r in rows]
        for name, keep in (("all", lambda K: True), ("stretches", lambda K: K > 0), ("reference", lambda K: K == 0)):
            sub = [x for x, K in got if keep(K)]
            if not sub:
                continue
            g = {k: gm([x[k] for x in sub]) for k in sub[0]}
            print(f"{mode:5s} {name:9s} {len(sub):3d} logs  " + "  ".join(f"{k} {g[k] / g['oracle']:.2f}o/{g[k] / g['gp']:.2f}g" for k in g))


if __name__ == "__main__":
    main()
