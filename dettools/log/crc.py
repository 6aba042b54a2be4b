"""CRC-32 for the log layer: zlib-ng's, the same CRC-32 as zlib's (the one MCAP specifies for
its chunks, summary and data section), several times faster (docs/performance.md).
Every log is checked chunk by chunk as it is read (LogReader validates CRCs) and summed as it
is written, and the marker channel names each frame by its CRC-32 (messages.marker), so a pass
over a 300 MB log computes several.

Importing this module makes mcap-python's reader and writer modules use it: they call
`zlib.crc32` on the module they imported, which has no option for another, so each of those
modules is handed zlib-ng's drop-in zlib module instead (the same functions, the same values).
"""

from __future__ import annotations

import mcap.data_stream
import mcap.records
import mcap.stream_reader
import mcap.writer
from zlib_ng import zlib_ng

crc32 = zlib_ng.crc32

for _module in (mcap.data_stream, mcap.records, mcap.stream_reader, mcap.writer):
    _module.zlib = zlib_ng
