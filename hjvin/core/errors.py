"""The one error type a user sees: a bad config value or input file, said in one line."""


class ConfigError(ValueError):
    """A bad config value or input file; the entry points print it as one line and exit 2."""


class FolderRefused(ConfigError):
    """The run folder is not this run's to write (another kind of run's, another config's, or
    another process's): refused before any work, and nothing is recorded in it."""
