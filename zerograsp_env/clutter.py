"""Drop objects into the pick area and let them settle: a scene fully determined by the seed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .simulation import CellSimulation

__all__ = ["ClutterConfig", "drop_and_settle"]


@dataclass(frozen=True)
class ClutterConfig:
    """How objects are dropped.

    Attributes:
        drop_height_m: Height of the lowest point of the first object above the table [m].
        gap_m: Vertical gap between successive objects' bounding spheres [m].
        max_settle_time_s: Simulated time after which settling stops regardless [s].
        rest_linear_speed_m_s: Below this linear speed (and the angular one) an object is at rest.
        rest_angular_speed_rad_s: Angular speed threshold of "at rest".
        rest_duration_s: All objects must stay at rest this long [s].
        max_redrops: Objects that end outside the pick area are dropped again at most this often.
    """

    drop_height_m: float = 0.02
    gap_m: float = 0.01
    max_settle_time_s: float = 4.0
    rest_linear_speed_m_s: float = 0.001
    rest_angular_speed_rad_s: float = 0.02
    rest_duration_s: float = 0.3
    max_redrops: int = 3


def drop_and_settle(sim: CellSimulation, rng: np.random.Generator, config: ClutterConfig) -> list[int]:
    """Drop every object of ``sim`` into the pick area and simulate until all are at rest.

    Objects are stacked above random points of the pick area with uniformly random
    orientations, released together, and simulated until at rest. Objects that end outside the
    pick area (with a 3 cm margin) are dropped again; after ``max_redrops`` tries they are
    removed from the cell.

    Returns:
        Indices of the objects removed because they could not be placed.
    """
    layout = sim.layout
    center = np.asarray(layout.pick_center_m)
    half = np.asarray(layout.pick_half_size_m)
    radii = [float(np.max(np.linalg.norm(a.vertices_m, axis=1))) for a in sim.objects]
    pending = list(range(sim.num_objects))
    removed: list[int] = []
    for attempt in range(config.max_redrops + 1):
        z = config.drop_height_m
        for i in pending:
            xy = center + rng.uniform(-1.0, 1.0, size=2) * np.maximum(half - 0.6 * radii[i], 0.01)
            quat_xyzw = Rotation.random(random_state=rng).as_quat()
            sim.set_object_pose(i, np.array([xy[0], xy[1], z + radii[i]]), np.roll(quat_xyzw, 1))
            z += 2.0 * radii[i] + config.gap_m
        _settle(sim, config)
        outside = [
            i
            for i in range(sim.num_objects)
            if i not in removed and not _in_pick_area(sim, i, center, half + 0.03)
        ]
        if not outside:
            return removed
        if attempt == config.max_redrops:
            break
        pending = outside
    for i in outside:
        sim.remove_object(i)
        removed.append(i)
    _settle(sim, config)
    return removed


def _in_pick_area(sim: CellSimulation, i: int, center: np.ndarray, half: np.ndarray) -> bool:
    p = sim.object_position(i)
    return bool(np.all(np.abs(p[:2] - center) <= half) and -0.01 < p[2] < 0.3)


def _settle(sim: CellSimulation, config: ClutterConfig) -> None:
    dt = sim.model.opt.timestep
    rest_steps_needed = int(round(config.rest_duration_s / dt))
    rest_steps = 0
    for _ in range(int(config.max_settle_time_s / dt)):
        sim.step()
        at_rest = all(
            lin < config.rest_linear_speed_m_s and ang < config.rest_angular_speed_rad_s
            for lin, ang in (sim.object_speed(i) for i in range(sim.num_objects))
        )
        rest_steps = rest_steps + 1 if at_rest else 0
        if rest_steps >= rest_steps_needed:
            return
