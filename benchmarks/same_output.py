"""Behaviour unchanged: run every pass on a fixed set of sim logs with two versions of dettools and
compare the logs they write topic by topic, message by message.

A refactor must not change what any command writes. This script makes the logs with the `det` of
the working tree and with the package at another git revision (checked out into a temporary
worktree and run with this interpreter), then compares every pair of logs: each topic's messages
(log time, publish time, sequence, bytes), channel schemas and metadata, attachments and metadata
records. Provenance may differ only in the fields named by --ignore-field (none by default), and
in two ways that follow from the two checkouts being in different folders: the shipped models'
absolute paths (compared from dettools/models/ on), and therefore the sha256 of each input log
after the first that names one (input_sha256 is left out: the input itself is compared).

Examples:
  python benchmarks/same_output.py --against HEAD~3              # make both sets, compare
  python benchmarks/same_output.py --against main -o /tmp/same   # keep the logs there
  python benchmarks/same_output.py --compare A/ B/               # two folders made before
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader

from dettools import registry

ROOT = Path(__file__).resolve().parents[1]
# every method, in the order `make demo` gives them (the order is in the provenance)
ALL = ["spline", "fft", "fft-iterative", "linear", "smoothing-spline", "kalman", "gp", "diffusion", "regress", "csdi"]
assert sorted(ALL) == sorted(registry.METHODS), "same_output.py: ALL must name every method of dettools.registry"

# (name, det arguments with {d} for the folder): the demo's pipeline on every anomaly kind, with
# the paper's preset of detect beside the default and a classical controller beside the policy
def steps(kind: str, seed: int) -> list[tuple[str, list[str]]]:
    k = kind
    return [
        (f"{k}-session", ["record", "--source", "sim", "--speed", "L4" if seed % 2 else "L2", "--seed", str(seed), "--seconds", "4", "-o", f"{{d}}/{k}-session.mcap"]),
        (f"{k}-injected", ["inject", f"{{d}}/{k}-session.mcap", "--kind", k, "--interval", "50:80", "--seed", str(seed), "-o", f"{{d}}/{k}-injected.mcap"]),
        (f"{k}-detected", ["detect", f"{{d}}/{k}-injected.mcap", "-o", f"{{d}}/{k}-detected.mcap"]),
        (f"{k}-paper", ["detect", f"{{d}}/{k}-injected.mcap", "--preset", "paper", "-o", f"{{d}}/{k}-paper.mcap"]),
        (f"{k}-tracked", ["track", f"{{d}}/{k}-detected.mcap", "-o", f"{{d}}/{k}-tracked.mcap"]),
        (f"{k}-repaired", ["repair", f"{{d}}/{k}-tracked.mcap", *sum((["--method", m] for m in ALL), []), "-o", f"{{d}}/{k}-repaired.mcap"]),
        (f"{k}-robot", ["replay", f"{{d}}/{k}-repaired.mcap", "--target", "/angle/diffusion", "-o", f"{{d}}/{k}-robot.mcap"]),
        (f"{k}-robot-pi", ["replay", f"{{d}}/{k}-robot.mcap", "--target", "/imu/angle", "--controller", "pi", "-o", f"{{d}}/{k}-robot-pi.mcap"]),
    ]


# `make demo`'s own commands, exactly
DEMO = [
    ("demo-session", ["record", "--source", "sim", "--speed", "L2", "--seed", "0", "-o", "{d}/demo-session.mcap"]),
    ("demo-occlusion", ["inject", "{d}/demo-session.mcap", "--kind", "occlusion", "--interval", "60:90", "-o", "{d}/demo-occlusion.mcap"]),
    ("demo-detected", ["detect", "{d}/demo-occlusion.mcap", "-o", "{d}/demo-detected.mcap"]),
    ("demo-tracked", ["track", "{d}/demo-detected.mcap", "-o", "{d}/demo-tracked.mcap"]),
    ("demo-repaired", ["repair", "{d}/demo-tracked.mcap", *sum((["--method", m] for m in ALL), []), "-o", "{d}/demo-repaired.mcap"]),
    ("demo-robot", ["replay", "{d}/demo-repaired.mcap", "--target", "/angle/diffusion", "-o", "{d}/demo-robot.mcap"]),
    ("demo-robot-gt", ["replay", "{d}/demo-robot.mcap", "--target", "/imu/angle", "-o", "{d}/demo-robot-gt.mcap"]),
]
PLAN = DEMO + [s for i, kind in enumerate(registry.KINDS) for s in steps(kind, i)]


def make(folder: Path, package_root: Path) -> None:
    """Run PLAN with the dettools package at package_root (its parent on sys.path first)."""
    folder.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "PYTHONPATH": str(package_root), "OMP_NUM_THREADS": "2"}
    for name, args in PLAN:
        if (folder / f"{name}.mcap").exists():
            continue
        cmd = [sys.executable, "-m", "dettools", *[a.format(d=folder) for a in args]]
        r = subprocess.run(cmd, cwd=package_root, env=env, capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"{package_root}: {' '.join(args[:2])} failed:\n{r.stderr[-2000:]}")
        print(f"  {package_root.name}: {name}", file=sys.stderr)


def _paths(text: str) -> str:
    """A shipped model's path names the package's folder: compare it from dettools/models/ on."""
    return re.sub(r'[^"\\\s,]*/dettools/models/', "<package>/dettools/models/", text)


def _records(path: Path, ignore: set[str]) -> dict:
    ignore = ignore | {"input_sha256"}
    with open(path, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        chans = {}
        for ch in summary.channels.values():
            s = summary.schemas.get(ch.schema_id)
            meta = {k: v for k, v in ch.metadata.items() if k not in ignore}
            if "parameters" in meta:
                p = json.loads(meta["parameters"])
                meta["parameters"] = {k: v for k, v in p.items() if k not in ignore}
            chans[ch.topic] = (s.name if s else "", s.data if s else b"", ch.message_encoding, _paths(json.dumps(meta, sort_keys=True)))
        msgs: dict[str, list] = {}
        for _, ch, m in r.iter_messages(log_time_order=False):
            msgs.setdefault(ch.topic, []).append((m.log_time, m.publish_time, m.sequence, m.data))
        atts = [(a.name, a.media_type, a.log_time, a.data) for a in r.iter_attachments()]
        meta = []
        for m in r.iter_metadata():
            d = {k: v for k, v in m.metadata.items() if k not in ignore}
            if "parameters" in d:
                d["parameters"] = json.dumps({k: v for k, v in json.loads(d["parameters"]).items() if k not in ignore}, sort_keys=True)
            meta.append((m.name, _paths(json.dumps(d, sort_keys=True))))
    return {"channels": chans, "messages": msgs, "attachments": atts, "metadata": meta}


def compare(a: Path, b: Path, ignore: set[str]) -> list[str]:
    """Differences between the logs of two folders made from PLAN (empty: the same)."""
    out = []
    for name, _ in PLAN:
        x, y = _records(a / f"{name}.mcap", ignore), _records(b / f"{name}.mcap", ignore)
        for topic in sorted(set(x["channels"]) | set(y["channels"])):
            if x["channels"].get(topic) != y["channels"].get(topic):
                out.append(f"{name}: channel {topic} differs (schema, encoding or metadata)")
            mx, my = x["messages"].get(topic, []), y["messages"].get(topic, [])
            if len(mx) != len(my):
                out.append(f"{name}: {topic} has {len(mx)} messages against {len(my)}")
                continue
            bad = [i for i, (p, q) in enumerate(zip(mx, my)) if p != q]
            if bad:
                out.append(f"{name}: {topic}: {len(bad)} of {len(mx)} messages differ (first at {bad[0]})")
        if x["attachments"] != y["attachments"]:
            out.append(f"{name}: attachments differ")
        if x["metadata"] != y["metadata"]:
            out.append(f"{name}: metadata records differ")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--against", help="git revision to compare the working tree with")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"), help="compare two folders made before")
    ap.add_argument("-o", "--output", type=Path, default=None, help="folder for the two sets of logs (default: a temporary one)")
    ap.add_argument("--ignore-field", action="append", default=[], help="provenance field allowed to differ (repeatable)")
    args = ap.parse_args()
    ignore = set(args.ignore_field)
    if args.compare:
        a, b = args.compare
    else:
        if not args.against:
            ap.error("give --against REV or --compare A B")
        base = Path(args.output or tempfile.mkdtemp(prefix="same-output-"))
        tree = base / "rev"
        if not tree.exists():
            subprocess.run(["git", "worktree", "add", "--detach", str(tree), args.against], cwd=ROOT, check=True, capture_output=True)
        a, b = base / "against", base / "tree"
        print(f"making logs with {args.against} in {a}", file=sys.stderr)
        make(a, tree)
        print(f"making logs with the working tree in {b}", file=sys.stderr)
        shutil.rmtree(b, ignore_errors=True)  # the revision's logs are kept for the next run; the tree's are remade
        make(b, ROOT)
    diffs = compare(a, b, ignore)
    n = sum(len(_records(a / f"{name}.mcap", ignore)["messages"]) for name, _ in PLAN)
    if diffs:
        print("\n".join(diffs))
        sys.exit(f"{len(diffs)} differences over {len(PLAN)} logs")
    print(f"same: {len(PLAN)} logs, {n} topics compared message by message")


if __name__ == "__main__":
    main()
