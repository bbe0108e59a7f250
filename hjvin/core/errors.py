"""The one error type a user sees: a bad config value or input file, said in one line."""


class ConfigError(ValueError):
    """A bad config value or input file; the entry points print it as one line and exit 2."""
