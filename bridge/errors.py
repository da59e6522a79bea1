"""The exception tree of the links. Adapters wrap library errors with ``raise ... from``."""

from __future__ import annotations


class BridgeError(Exception):
    """Base of every error raised by `bridge`."""


class LinkConfigError(BridgeError, ValueError):
    """A malformed link configuration (zenoh endpoint, CAN interface, noise preset, ...)."""


class FrameError(BridgeError):
    """A truncated, corrupt or inconsistent video frame. Callers count it and go on."""


class FrameSourceError(BridgeError):
    """A frame source cannot be opened: missing or busy device, unreadable file."""


class CanMessageError(BridgeError):
    """A CAN frame that is not a valid message of ours: unknown id, bad length, bad checksum."""


class CanBusError(BridgeError):
    """The CAN bus cannot be opened or used (hub down, interface missing)."""


class RecordingError(BridgeError):
    """A wire recording is missing, truncated or of a foreign format."""


class ZenohSessionError(BridgeError):
    """A zenoh session cannot be opened (listen endpoint in use, zenoh failed to start)."""


class RunLogError(BridgeError):
    """The rerun run log cannot be written, merged, verified or read back (bad path, damaged
    .rrd)."""
