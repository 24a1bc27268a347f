"""``canmon learn``: commissioning a model bundle from a user's healthy recordings of an engine.

Stages: the recordings read into aligned, checked 100 Hz segments (`recordings`) and screened for
what is not normal (`screening`), numpy only; labelled windows cut from them with faults injected
(`windows`); a detection campaign on recorded data (`campaign`); the fit itself (`fit`).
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
