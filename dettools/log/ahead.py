"""ahead(): run an iterator a few items ahead of its consumer, in a thread of its own;
ahead_map(): a function over an iterator's items on a few threads, in the items' order.

A pass that reads, decodes and finds the marker on each frame (all in OpenCV or zstd, which let
go of the GIL) and then compares it (numpy, which does too) can keep both cores busy: the thread
decodes frame i + 1 while the pass compares frame i. The items and their order are the
iterator's own, so the pass's output is the same; only the time changes.
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")
R = TypeVar("R")
_END = object()


def ahead(items: Iterable[T], depth: int = 4) -> Iterator[T]:
    """The items of `items`, produced by a thread at most `depth` ahead of the caller. An
    exception the iterator raises is raised here, at the item where it happened; a caller that
    stops early stops the thread (at its next item)."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(x) -> bool:
        while not stop.is_set():
            try:
                q.put(x, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def run():
        try:
            for x in items:
                if not put((x, None)):
                    return
            put((_END, None))
        except BaseException as e:  # handed to the consumer, raised there
            put((_END, e))

    t = threading.Thread(target=run, name="dettools-ahead", daemon=True)
    t.start()
    try:
        while True:
            x, err = q.get()
            if err is not None:
                raise err
            if x is _END:
                return
            yield x
    finally:
        stop.set()
        t.join()


def ahead_map(fn: Callable[[T], R], items: Iterable[T], workers: int, depth: int = 8) -> Iterator[R]:
    """fn(x) for each item of `items`, in their order, computed on `workers` threads at most
    `depth` items ahead of the caller (a pass whose frames are decoded faster than one thread
    decodes them: cv2.imdecode lets go of the GIL). `items` is read in the caller's thread. An
    exception fn raises is raised here, at its item; a caller that stops early waits for at most
    `depth` items already started."""
    if workers <= 1:
        yield from (fn(x) for x in items)
        return
    with ThreadPoolExecutor(workers, thread_name_prefix="dettools-map") as ex:
        pending: deque = deque()
        for x in items:
            pending.append(ex.submit(fn, x))
            if len(pending) >= depth:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
