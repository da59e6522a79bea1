"""The exception tree of the Simulator-PC."""

from __future__ import annotations


class SimulatorError(Exception):
    """Base of every error raised by `simulator_pc`."""


class TrackFileError(SimulatorError):
    """A track file is missing, unreadable or malformed; the message names file, field, problem."""


class VehicleConfigError(SimulatorError, ValueError):
    """Physically impossible vehicle parameters."""


class CameraConfigError(SimulatorError, ValueError):
    """Impossible camera parameters (size, field of view, mounting)."""


class ConfigError(SimulatorError, ValueError):
    """A malformed configuration file or option."""
