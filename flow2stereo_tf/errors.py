"""User-facing errors.

Library code raises :class:`Flow2StereoError` (or a subclass) for mistakes a
person can fix: a missing file, a corrupt PNG, a wrong shape, a bad config
key.  The CLI prints the message without a traceback and exits with status 2.
Programming errors stay ordinary Python exceptions.
"""


class Flow2StereoError(Exception):
    """A mistake in the user's input (files, shapes, config)."""


class DataError(Flow2StereoError):
    """A data file or folder is missing, corrupt or has the wrong layout."""


class ConfigError(Flow2StereoError):
    """A config file or value is invalid."""


class CheckpointError(Flow2StereoError):
    """A checkpoint is missing or does not fit the model."""


class ShapeError(Flow2StereoError):
    """An array or tensor has the wrong rank, size, channel count or dtype."""


class TrainingDiverged(Flow2StereoError):
    """The loss became NaN or Inf; the last good checkpoint is kept."""
