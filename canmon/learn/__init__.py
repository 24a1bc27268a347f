"""``canmon learn``: commissioning a model bundle from a user's healthy recordings of an engine.

The first stage reads the recordings into aligned, checked 100 Hz segments (`recordings`) and
screens them for what is not normal (`screening`): numpy only, no torch.
"""

from canmon.learn.recordings import FileReport, Recordings, RecordingsError, Segment, read_recordings
from canmon.learn.screening import ChannelStats, Excluded, Finding, Screened, screen

__all__ = [
    "ChannelStats",
    "Excluded",
    "FileReport",
    "Finding",
    "Recordings",
    "RecordingsError",
    "Screened",
    "Segment",
    "read_recordings",
    "screen",
]
