"""The allocator setting (dettools/runtime.py): decoded frames reuse freed memory instead of
faulting in fresh pages from the kernel."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from dettools import runtime

# decode every frame of a log in a fresh interpreter; print the minor page faults per frame
DECODE = """
import resource, sys
from dettools import runtime
if sys.argv[2] == "tuned":
    assert runtime.tune_allocator()
from dettools.log import LogReader, messages
with LogReader(sys.argv[1]) as r:
    data = [m.data for _, _, m in r.messages(["/camera/image"], log_time_order=True)]
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for x in data:
    messages.decode_image(x)
print((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / len(data))
"""


def faults(log, mode: str) -> float:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", DECODE, str(log), mode], capture_output=True, text=True, env=env, check=True)
    return float(out.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_tuned_decoding_faults_in_no_fresh_pages_a_frame(sim_log_720):
    """A 720 x 720 frame is 1.5 MB decoded (380 pages): with glibc's defaults, in a process that
    has just read the log, they are faulted in afresh for every frame (about 730 faults a frame
    on this project's machines); tuned, about 9."""
    tuned, default = faults(sim_log_720, "tuned"), faults(sim_log_720, "default")
    assert tuned < 50
    assert default > 5 * max(tuned, 1)


def test_the_environment_wins(monkeypatch):
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "131072")
    assert runtime.tune_allocator() is False
