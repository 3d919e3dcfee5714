"""The project's own exceptions: every failure a user can cause or meet has a name here."""


class GsError(Exception):
    """Base class of every error `gs` raises on purpose."""


class ConfigError(GsError):
    """A config file, scenario or `--set` override is invalid; the message names key, value, file."""


class LinkError(GsError):
    """A swarm link or one of its UAVs cannot be opened, used or understood."""


class TargetError(GsError):
    """The target source cannot be opened or used."""


class NotSupportedError(GsError):
    """A backend deliberately lacks a capability (see the README's capability table)."""


class RecordingError(GsError):
    """A flight log cannot be written or read."""
