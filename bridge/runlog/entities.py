"""The names both PCs log under in one run's recording: application, timelines, roles, entities.

Like the video header and the DBC, these names are a contract between the two processes: the
simulator-pc and the system-pc log into the same recording, so what one logs lines up with what
the other logs (same ``frame`` numbers) and the view layout (`bridge.runlog.blueprint`) finds it.
"""

from __future__ import annotations

from typing import Final, Literal

APPLICATION_ID: Final = "rlsteer"
TIMELINE_FRAME: Final = "frame"
"""Sequence timeline: the video frame sequence number from the frame header (the same on both
PCs)."""
TIMELINE_SIM: Final = "sim_time"
"""Duration timeline: simulation time. rerun adds ``log_time`` (wall clock) itself."""
ROLES: Final = ("system", "simulator")
Role = Literal["system", "simulator"]


class Entities:
    """The entity paths both processes log to, and the blueprint lays out.

    Who logs what: ``simulator`` = simulator-pc, ``system`` = system-pc.
    """

    CAMERA_RAW: Final = "camera/raw"
    """simulator: the rendered frame before the analog noise (JPEG)."""
    CAMERA_NOISY: Final = "camera/noisy"
    """system: the frame as received (JPEG)."""
    MARKS: Final = "camera/noisy/marks"
    """system: detected road marks, pixel coordinates drawn over :attr:`CAMERA_NOISY`."""
    ACSD: Final = "perception/acsd"
    """system: the ACSD vector (bar chart)."""
    NEIGHBOURS: Final = "situation/neighbours"
    """system: k nearest stored situations, distance per situation id (bar chart)."""
    SITUATION: Final = "learning/situation"
    """system: id of the matched situation (the state s)."""
    ACTION: Final = "learning/action"
    """system: the action index 0..10 (0 = sharp left)."""
    REWARD: Final = "learning/reward"
    TD_ERROR: Final = "learning/td_error"
    Q_TABLE: Final = "learning/q_table"
    """system: Q(s, a) as a (situations x actions) tensor; visit counts under ``.../counts``."""
    SMOOTHNESS: Final = "driving/smoothness"
    LATERAL_ERROR: Final = "driving/lateral_error_m"
    """simulator: ground truth lateral offset d [m], positive = left of the centreline."""
    STEER: Final = "driving/steer_rad"
    """simulator: steering angle applied by the EPS [rad], positive = left."""
    LATENCY: Final = "latency"
    """prefix for per-stage latencies, e.g. ``latency/frame_to_command_ms``."""
    ROAD: Final = "map/road"
    """simulator: static road centreline and edges (world metres)."""
    VEHICLE: Final = "map/vehicle"
    """simulator: the vehicle pose on the map."""
    CAN_LOG: Final = "log/can"
    """both: CAN traffic worth a line (rejects, watchdog)."""
    FAULTS: Final = "log/faults"
    """both: faults, restarts, corrupt frames."""


__all__ = ["APPLICATION_ID", "ROLES", "TIMELINE_FRAME", "TIMELINE_SIM", "Entities", "Role"]
