"""The one error type of bad input: a config field, a flag or a checkpoint,
reported by the CLIs as one line naming it."""


class ConfigError(ValueError):
  """A config field is out of range (one-line message naming the field)."""
