"""The shape of every pass: read one log, check it has what the pass reads and lacks what it adds,
copy it forward into a new log with the pass's own topics, and record the pass.

A stage declares what it reads and adds; `Pass` does the rest:

    with Pass(log, out, "det track", reads={topics.CAMERA_IMAGE: topics.SCHEMA_IMAGE},
              adds=[topics.ANGLE_CAMERA], force=force) as p:
        yaw = ...                                  # the stage's own work, on p.reader
        with p.writer(parameters) as w:            # provenance, atomic write, the pass record
            w.copy_forward(p.reader, on_frame)     # every input record, and the stage's own

The output is written under a temporary name and renamed into place when the `writer` block ends
without an error (LogWriter); on an error nothing is left. The input is never modified.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dettools.errors import DetError, InputError, OutputError
from dettools.log.reader import LogReader
from dettools.log.writer import LogWriter, provenance


def _hinted(topics_: dict[str, str] | Iterable[str]) -> dict[str, str]:
    return dict(topics_) if isinstance(topics_, dict) else {t: "" for t in topics_}


@dataclass
class Plan:
    """What a pass writes, worked out before its copy, so that several passes of one command can
    share one copy of the log (Pass.write): its pass record's parameters, the model files it
    read, the topics it writes, on_frame(writer, i, message) writing its messages beside frame i,
    and what the stage's run returns. size_factor: the output's size against the input's."""

    params: dict
    topics: Iterable[str]
    on_frame: Callable
    result: Any = None
    models: tuple = ()
    size_factor: float = 1.0


class Pass:
    """One pass from `log` to `out`.

    reads: {topic: schema name} the pass needs with messages (LogReader.require's errors).
    needs: {topic: hint} channels that must exist but may be empty (an empty /fdd/intervals
      says detection ran and found nothing): "no /fdd/intervals: run `det detect` first".
    adds: the topics this pass writes, or {topic: hint}; one already in the log is refused:
      "already has /angle/gp" (a pass adds, it never rewrites).
    origin: the log the provenance names, when `log` is an intermediate of a longer command.
    log: the input's path, or a LogReader of it the caller holds open (and closes), so that what
      it has read already (the frame times, the angles) is not read again.
    """

    def __init__(self, log: str | Path | LogReader, out: str | Path, tool: str, *, reads: dict[str, str] | None = None,
                 needs: dict[str, str] | None = None, adds: dict[str, str] | Iterable[str] = (), force: bool = False,
                 origin: str | Path | None = None):
        self._own = not isinstance(log, LogReader)
        self.reader: LogReader | None = None if self._own else log
        self.log, self.out, self.tool, self.force = Path(log if self._own else log.path), Path(out), tool, force
        self.origin = Path(origin) if origin else self.log
        self.reads, self.needs, self.adds = dict(reads or {}), dict(needs or {}), _hinted(adds)

    def __enter__(self) -> Pass:
        # the output is refused before any work (LogWriter checks again when it opens it)
        if self.out.exists() and not self.force:
            raise OutputError(self.out, "already exists (use --force to overwrite)")
        if self._own:
            self.reader = LogReader(self.log)
        try:
            self.check(self.reader)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self._own:
            self.reader.close()

    def check(self, r: LogReader) -> None:
        """The input has what this pass reads and lacks what it adds (InputError, one line)."""
        for topic, schema in self.reads.items():
            r.require(topic, schema)
        have = r.channels()
        for topic, hint in self.needs.items():
            if topic not in have:
                raise InputError(self.log, f"no {topic}" + (f": {hint}" if hint else ""))
        for topic, hint in self.adds.items():
            if topic in have:
                raise InputError(self.log, f"already has {topic}" + (f"; {hint}" if hint else ""))

    def write(self, plans: list[Plan]) -> None:
        """The output: the input copied forward once, with every plan's messages beside each
        frame (the plans in order), each plan's topics (among this pass's adds) made with its
        own provenance and each plan recorded as a pass of its own, in order: the messages and
        records the separate passes would write one after the other, in one copy."""
        for pl in plans:
            if not set(pl.topics) <= set(self.adds):
                raise DetError(f"{self.tool}: a plan writes {sorted(set(pl.topics) - set(self.adds))}, which the pass does not add")
        provs = [provenance(self.tool, pl.params, [self.origin, *pl.models]) for pl in plans]  # each input hashed once (file_sha256)
        need = int(max(pl.size_factor for pl in plans) * self.log.stat().st_size)
        with LogWriter(self.out, force=self.force, provenance=provs[0], inputs=[self.log], expected_bytes=need) as w:
            w.topic_provenance.update({t: prov for pl, prov in zip(plans, provs) for t in pl.topics})
            w.copy_forward(self.reader, lambda i, msg: [pl.on_frame(w, i, msg) for pl in plans])
            for prov in provs:
                w.add_pass(prov)

    @contextmanager
    def writer(self, parameters: dict, models: Iterable[str | Path] = (), size_factor: float = 1.0,
               extra_bytes: int = 0) -> Iterator[LogWriter]:
        """The output log, its channels made with this pass's provenance (tool, version,
        parameters, and the sha256 of the input and of every model file the pass read). The
        pass is recorded when the block ends without an error, and the file renamed into place.
        size_factor, extra_bytes: the free disk to insist on, against the input's size."""
        prov = provenance(self.tool, parameters, [self.origin, *models])
        need = int(size_factor * self.log.stat().st_size) + extra_bytes
        with LogWriter(self.out, force=self.force, provenance=prov, inputs=[self.log], expected_bytes=need) as w:
            yield w
            w.add_pass(prov)
