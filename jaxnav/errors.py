"""The error every layer raises for a setting that cannot work (the CLIs print it as one line, exit 2)."""


class ConfigError(ValueError):
    """A configuration value that cannot work; the message names the flag."""
