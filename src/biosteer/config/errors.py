"""The one error type for bad configuration."""


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of range.

    The message starts with the dotted path of the offending key (``law.k: ...``) and says what
    is allowed.
    """
