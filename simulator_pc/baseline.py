"""A model-based baseline: pure pursuit on the ground truth, the reference for learned policies.

This is the "explicit modelling" approach the paper contrasts RL with (§2): it knows the road
geometry and the vehicle's wheelbase exactly. Steering towards a point on the centreline a
look-ahead distance ahead (pure pursuit, Coulter 1992): ``delta = atan(2 L y_l / l_d^2)`` with
``y_l`` the look-ahead point's lateral position in the vehicle frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from simulator_pc.road import Road
from simulator_pc.vehicle import VehicleParams, VehicleState


@dataclass(frozen=True)
class PurePursuit:
    """Pure pursuit with a speed-dependent look-ahead ``max(min_lookahead_m, lookahead_s * v)``."""

    lookahead_s: float = 0.6
    min_lookahead_m: float = 5.0

    def steer_rad(
        self, road: Road, vehicle: VehicleParams, state: VehicleState, s_m: float
    ) -> float:
        ld = max(self.min_lookahead_m, self.lookahead_s * state.speed_mps)
        tx, ty = road.to_world(s_m + ld, 0.0)
        dx, dy = float(tx) - state.x_m, float(ty) - state.y_m
        c, s = math.cos(state.yaw_rad), math.sin(state.yaw_rad)
        x_l = dx * c + dy * s
        y_l = -dx * s + dy * c
        dist2 = max(x_l * x_l + y_l * y_l, 1e-6)
        delta = math.atan(2.0 * vehicle.wheelbase_m * y_l / dist2)
        return max(-vehicle.max_steer_rad, min(vehicle.max_steer_rad, delta))

    def command(self, road: Road, vehicle: VehicleParams, state: VehicleState, s_m: float) -> int:
        """The nearest of the 11 discrete commands, for a like-for-like comparison with RL."""
        return vehicle.steer_to_command(self.steer_rad(road, vehicle, state, s_m))
