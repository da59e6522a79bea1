"""Zenoh key expressions of rlsteer, in one place so both PCs agree on them."""

from __future__ import annotations

import re

from bridge.errors import LinkConfigError

DEFAULT_VEHICLE_ID = "ego"
PREFIX = "rlsteer"

_VEHICLE_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def check_vehicle_id(vehicle_id: str) -> str:
    """Return ``vehicle_id`` if it is one plain key chunk (no ``/``, ``*``, ``$``, ``?``, ``#``)."""
    if not isinstance(vehicle_id, str) or not _VEHICLE_ID.match(vehicle_id):
        raise LinkConfigError(
            f"vehicle id {vehicle_id!r}: use 1-64 letters, digits, '_', '-' or '.'"
        )
    return vehicle_id


def camera(vehicle_id: str = DEFAULT_VEHICLE_ID) -> str:
    """``rlsteer/<id>/camera/jpeg``: payload JPEG bytes, attachment the frame header."""
    return f"{PREFIX}/{check_vehicle_id(vehicle_id)}/camera/jpeg"


def telemetry(vehicle_id: str = DEFAULT_VEHICLE_ID) -> str:
    """``rlsteer/<id>/telemetry``: UTF-8 JSON object of ground truth, for evaluation only."""
    return f"{PREFIX}/{check_vehicle_id(vehicle_id)}/telemetry"
