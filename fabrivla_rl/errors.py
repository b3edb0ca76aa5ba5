"""One error family: the CLI turns these into one readable line and a non-zero exit.

Anything that is not a :class:`FabriVLAError` is a bug and keeps its traceback.
"""


class FabriVLAError(Exception):
    """Base class of every error a user can cause by bad input."""


class ConfigurationError(FabriVLAError, ValueError):
    """A bad option: unknown task name, wrong split, impossible size, ...

    ``settings``: the names of the settings the message is about, as the library calls them;
    the CLI writes them as its flags (:func:`fabrivla_rl.options.flag_message`).
    """

    def __init__(self, message: str, *, settings: tuple[str, ...] = ()):
        super().__init__(message)
        self.settings = tuple(settings)


class DataError(FabriVLAError):
    """A missing, corrupt or mismatched dataset, checkpoint or buffer."""


class CalibrationError(FabriVLAError, ValueError):
    """Conformal calibration cannot be done as asked (bad alpha, too few samples, NaN scores)."""


class EnvError(FabriVLAError, RuntimeError):
    """The simulator was driven outside its contract (NaN action, step after the episode ended)."""
