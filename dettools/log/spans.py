"""One log's frames in time spans, each read by a worker process, and the workers' results
stitched into those of one pass over every frame (`--jobs N` on one log: docs/performance.md, "One
log on several cores").

A pass that carries state from frame to frame (FDD's running baseline, the marker search round
the marker of the frame before) cannot start cold in the middle of a log. So each span's worker
reads from `warm_ns` before its own first frame, and gives, with each frame's results, the
pass's state after that frame in a form two runs can compare (`Part.state`). Where a span's
state equals the span before's at a frame of their overlap, the rest of the span is what one
pass gives: from that frame on, both read the same frames from the same state. Where no frame
of the overlap agrees (an anomaly longer than it), the span is read again from four times as
far back, and at the worst from the log's first frame, which is the one pass itself. So the
stitched result is always the single pass's; only the work varies.

    spans = plan(reader, topic, jobs)
    part = run(worker, (path, ...), spans, jobs)   # worker(k, path, ..., span) -> (k, Part)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from dettools.runtime import imap

WARM_FRAMES = 16  # frames a span's worker reads before its own first: FDD's state is its last 5 D's
MIN_SPAN = 300  # frames: a log shorter than two spans of this is read in one pass
SPANS_PER_JOB = 2  # spans per worker process: the progress moves span by span


@dataclass(frozen=True)
class Span:
    """Own frames: start_ns <= log time < end_ns (None: from the first, to the last frame).
    The worker reads from start_ns - warm_ns."""

    start_ns: int | None
    end_ns: int | None
    warm_ns: int = 0

    @property
    def read_from(self) -> int | None:
        return None if self.start_ns is None else self.start_ns - self.warm_ns


@dataclass
class Part:
    """A worker's results, one per frame it read, in frame order: times (m,) int64 ns; rows,
    arrays of m along their first axis; state, m values: the pass's state after each frame,
    None where it is not to be compared (a value that equals another exactly when the rest of
    the pass will)."""

    times: np.ndarray
    rows: dict[str, np.ndarray]
    state: list

    def __len__(self) -> int:
        return len(self.times)

    def cut(self, a: int, b: int | None = None) -> Part:
        return Part(self.times[a:b], {k: v[a:b] for k, v in self.rows.items()}, self.state[a:b])

    def own(self, span: Span) -> int:
        """How many of the frames are the span's own (not its warm-up)."""
        return len(self) if span.start_ns is None else int(np.count_nonzero(self.times >= span.start_ns))


def plan(reader, topic: str, jobs: int) -> list[Span]:
    """The spans of `topic`'s frames for `jobs` processes: one (the whole log) for jobs 1 or a
    short log, else up to SPANS_PER_JOB a job of at least MIN_SPAN frames, of equal time."""
    n, t0, t1 = reader.count(topic), reader.start_ns, reader.end_ns
    k = min(n // MIN_SPAN, jobs * SPANS_PER_JOB) if jobs > 1 else 1
    if k < 2 or t1 <= t0:
        return [Span(None, None)]
    cuts = [t0 + (t1 - t0) * j // k for j in range(1, k)]
    warm = WARM_FRAMES * max(1, (t1 - t0) // max(1, n - 1))  # the frame period, about
    return [Span(a, b, 0 if a is None else warm) for a, b in zip([None, *cuts], [*cuts, None])]


def stitch(parts: list[Part], spans: list[Span], redo: Callable[[Span], Part]) -> Part:
    """The parts of consecutive spans as one pass's (module docstring); redo(span) reads a span
    again (with a longer warm-up)."""
    out = parts[0]
    for part, span in zip(parts[1:], spans[1:]):
        if part.own(span) == 0:  # no frame of its own (a pause in the camera's stream): nothing to add
            continue
        for _ in range(64):  # a warm-up 4^64 times longer reaches the first frame of any log
            m = len(part) - part.own(span)  # the warm-up: the last m frames of `out`
            tail = out.cut(len(out) - m) if m <= len(out) else None
            same = tail is not None and np.array_equal(tail.times, part.times[:m])
            k = next((k for k in range(m) if same and part.state[k] is not None and part.state[k] == tail.state[k]), None)
            if k is not None or (same and m == len(out)):  # agreed at frame k, or read from the first frame
                k = -1 if k is None else k
                break
            span = replace(span, warm_ns=4 * max(1, span.warm_ns))
            part = redo(span)
        else:
            raise RuntimeError(f"the span from {span.start_ns} ns does not meet the frames before it")  # a bug, not the log's
        keep = len(out) - m + k + 1  # out's frames up to the agreeing one, then the part's after it
        head, rest = out.cut(0, keep), part.cut(k + 1)
        out = Part(np.concatenate([head.times, rest.times]), {key: np.concatenate([head.rows[key], rest.rows[key]]) for key in out.rows},
                   head.state + rest.state)
    return out


def run(worker: Callable, args: tuple, spans: list[Span], jobs: int, progress=None, total: int = 0, ray: str | None = None) -> Part:
    """worker(k, *args, span) -> (k, Part) for every span, on `jobs` processes or as Ray tasks
    (ray: auto or an address; dettools.runtime.imap), stitched; progress(frames done, total) as
    each span finishes. worker is a top-level function."""
    parts: dict[int, Part] = {}
    done = 0
    for k, part in imap(worker, [(k, *args, s) for k, s in enumerate(spans)], jobs, ray):
        parts[k] = part
        done += part.own(spans[k])
        if progress:
            progress(done, total)
    return stitch([parts[k] for k in range(len(spans))], spans, lambda s: worker(-1, *args, s)[1])
