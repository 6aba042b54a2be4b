"""dettools: record-and-replay toolkit for vision-based telemanipulation logs (MCAP).

The pipeline, one stage per module, each reading topics from a log and adding its own:
record -> inject -> detect -> track -> repair -> replay -> report, over one log I/O layer (dettools.log).
"""

__version__ = "0.2.0"
