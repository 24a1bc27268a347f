"""CAN logs for replay: a fast candump reader, one reader for every python-can format, log writers.

Reading yields `FrameBatch`es, numpy arrays over one chunk of frames that convert to and from
`can.Message`:

* ``.log`` / ``.log.gz`` (``candump -L``, or candump's screen output with ``-ta`` / ``-tz`` / ``-td``
  timestamps): canmon's reader (`candump`, with the per-line grammar in `candump_line`).
* ``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.mf4``, ``.db`` (and ``.gz`` of ``.asc``, ``.trc``,
  ``.csv``, ``.blf``): python-can's readers, batched (`pycan`).

Bad input never raises out of iteration: every line is a frame, skipped (blank, comment, ``DROPCOUNT``)
or malformed (a `BadLine` with its 1-based line number, the reason and the text). A file cut mid-line
(its last line has no newline) or a BLF file shorter than its header says is reported as such; a
frame on a cut line is not used, whatever it parses to.

The modules, each importing only those above it:

* `batch`: the data model (`FrameBatch`, `BadLine`, `LogStats`).
* `candump_line`: one candump line by can-utils' grammar.
* `compressed`: opening a file, gunzipped as it is read.
* `candump`: the numpy candump reader over chunks of lines.
* `pycan`: python-can's readers, with line counting, restarts and error limits.
* `formats`: the suffixes read and written, and the format of a file name.
* `reader`: `open_log` / `read_log`, dispatching on the suffix.
* `writer`: `open_writer` / `LogWriter`.

The package's API is what this module exports; the submodules' other names serve each other.
"""

from canmon.bus.logs.batch import DEFAULT_CHUNK_LINES, TEXT_LIMIT, BadLine, FrameBatch, LogStats
from canmon.bus.logs.candump import iter_candump_batches
from canmon.bus.logs.formats import READ_SUFFIXES, WRITE_SUFFIXES
from canmon.bus.logs.reader import LogFile, LogReadResult, open_log, read_log
from canmon.bus.logs.writer import LogWriter, open_writer

__all__ = [
    "DEFAULT_CHUNK_LINES",
    "READ_SUFFIXES",
    "TEXT_LIMIT",
    "WRITE_SUFFIXES",
    "BadLine",
    "FrameBatch",
    "LogFile",
    "LogReadResult",
    "LogStats",
    "LogWriter",
    "iter_candump_batches",
    "open_log",
    "open_writer",
    "read_log",
]
