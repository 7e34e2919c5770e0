"""One geometry for the planner: circles, polygons and the fence with their search structures."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from companion.apf.data import Obstacles
from companion.config import PlannerConfig
from companion.geometry.shapes import ShapeIndex, Shapes


class ObstacleField:
    """The obstacles of one geometry, their KD-tree / shape index and reaches; fixed once built."""

    def __init__(self, cfg: PlannerConfig, obstacles: Obstacles, shapes: Shapes) -> None:
        self.obstacles = obstacles
        self.shapes = shapes
        self.tree = cKDTree(obstacles.centers) if obstacles.m else None
        self.index = None if shapes.empty else ShapeIndex(shapes)
        self.reach_o = self._max_obstacle_reach(cfg)
        # Polygons and the fence repel within the band t of their boundary.
        self.reach_p = 0.0 if self.index is None else cfg.obstacle_warning_band_m
        idx = self.index
        self.disk_c = (obstacles.centers if idx is None
                       else np.concatenate([obstacles.centers, idx.disk_centers]))
        self.disk_r = obstacles.radii if idx is None else np.concatenate([obstacles.radii, idx.disk_radii])

    @property
    def empty(self) -> bool:
        """True without circles, polygons and fence: nothing but UAVs repels."""
        return self.tree is None and self.index is None

    def _max_obstacle_reach(self, cfg: PlannerConfig) -> float:
        """Centre distance within which some obstacle repels: the largest r_o + t."""
        if not self.obstacles.m:
            return 0.0
        return float(np.max(self.obstacles.radii)) + cfg.obstacle_warning_band_m
