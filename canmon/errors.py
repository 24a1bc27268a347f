"""One exception root for canmon. Each message names the offending thing and the rule it broke."""


class CanmonError(Exception):
    """Base class of every error canmon raises on purpose."""


class ScenarioError(CanmonError):
    """A scenario file is malformed: the message names the file, the key and the problem."""


class DbcError(CanmonError):
    """The DBC file is missing, unreadable, or does not match the channel table."""


class ModelError(CanmonError):
    """The model file or its card is missing, corrupt, or does not fit the monitor."""


class LogFormatError(CanmonError):
    """A log file cannot be read: unknown format, unreadable file."""


class InputError(CanmonError):
    """User-supplied data (a window, an array file) is invalid: the message names the row."""
