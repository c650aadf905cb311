"""User-facing errors.

Library code raises :class:`Flow2StereoError` (or a subclass) for mistakes a
person can fix: a missing file, a corrupt PNG, a wrong shape, a bad config
key.  The CLI prints the message without a traceback and exits with status 2.
Programming errors stay ordinary Python exceptions.
"""
import re

__all__ = ["Flow2StereoError", "DataError", "ConfigError", "CheckpointError", "ShapeError",
           "OutputError", "TrainingDiverged", "FolderInUse", "RunFolderInUse", "TrainingInterrupted",
           "tf_error_text"]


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


class OutputError(Flow2StereoError):
    """An output file or folder could not be written (a full disk, no permission)."""


class TrainingDiverged(Flow2StereoError):
    """The loss became NaN or Inf; the last good checkpoint is kept."""


class FolderInUse(Flow2StereoError):
    """Another live process writes into the same output folder (``folder_lock``)."""


class RunFolderInUse(FolderInUse):
    """Another live process trains into the same run folder."""


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT / SIGTERM stopped training after the steps done were saved.

    A KeyboardInterrupt, so code that stops on Ctrl-C still does; ``signal_number``,
    ``step`` and ``checkpoint`` (None when no step was done) say what was kept.
    """

    def __init__(self, message: str, signal_number: int, step: int, checkpoint):
        super().__init__(message)
        self.signal_number, self.step, self.checkpoint = signal_number, step, checkpoint


def tf_error_text(error: Exception) -> str:
    """The first line of a TF error without its ``{{function_node ...}}`` and ``[Op:...]`` noise."""
    text = getattr(error, "message", None) or str(error)
    lines = [ln for ln in re.sub(r"\{\{[^}]*\}\}", "", text).splitlines() if ln.strip()]
    return re.sub(r"\s*\[Op:.*$", "", lines[0]).strip() if lines else type(error).__name__

