"""The log I/O layer every stage stands on: read a log, write a new one, copy a log forward."""

from dettools.log.messages import Angle, Interval, decode_angle, decode_image, decode_interval
from dettools.log.reader import LogReader
from dettools.log.writer import LogWriter, provenance

__all__ = [
    "Angle",
    "Interval",
    "LogReader",
    "LogWriter",
    "decode_angle",
    "decode_image",
    "decode_interval",
    "provenance",
]
