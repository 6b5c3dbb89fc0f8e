"""The exception types of auv-excite.

Each derives from the built-in type a caller would expect (``ValueError``), so that
``except ValueError`` keeps working, and carries a message that says what was wrong and
what is allowed.
"""

__all__ = ["AuvExciteError", "VehicleFileError", "ProfileError", "ModelError"]


class AuvExciteError(ValueError):
    """Base class of every error raised on bad input by auv-excite."""


class VehicleFileError(AuvExciteError):
    """A vehicle parameter file is missing a parameter, has an unknown one, or a bad value."""


class ProfileError(AuvExciteError):
    """A profile file or array is malformed (format, shape, NaN, grid, bounds)."""


class ModelError(AuvExciteError):
    """A model was asked for something it does not have (channel, parameter, shape)."""
