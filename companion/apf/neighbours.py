"""Neighbour candidates: UAV pairs and vehicle-obstacle pairs within reach plus a skin (Verlet)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from companion.apf.arrays import FloatArray, IntArray
from companion.apf.field import ObstacleField
from companion.config import PlannerConfig

# Neighbour lists are searched this far beyond the reach and reused until some vehicle has
# moved far enough to bring a new pair into range (a Verlet list): at 10 m/s and 10 Hz one
# search serves about five ticks. The pairs in range are the same as a fresh search's.
NEIGHBOUR_SKIN_M = 10.0


def _tree(p: FloatArray) -> cKDTree:
    """A KD-tree rebuilt every tick: unbalanced, uncompacted builds twice as fast here."""
    return cKDTree(p, balanced_tree=False, compact_nodes=False)


@dataclass(frozen=True)
class Candidates:
    """Neighbour candidates found at ``anchor``: UAV pairs (a < b) and vehicle-obstacle pairs."""

    ids: IntArray
    anchor: FloatArray  # (N, 2) positions at the search
    reach_u: float  # UAV pairs within this distance at the anchor are in (a, b)
    a: IntArray
    b: IntArray
    reach_o: float  # vehicle-obstacle pairs within this centre distance are in (i, k)
    i: IntArray
    k: IntArray
    obstacles: bool  # there were obstacles to search (else vehicle motion alone decides)
    # Polygons (rows pi near polygons pk) and the fence (rows fr near it) within reach_p.
    reach_p: float = 0.0
    pi: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    pk: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    fr: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def serves(self, ids: IntArray, p: FloatArray, reach_u: float, reach_o: float,
               reach_p: float = 0.0) -> bool:
        """True if every pair now within reach_u / reach_o is among the candidates."""
        if self.ids.shape != ids.shape or not np.array_equal(self.ids, ids):
            return False
        if not ids.size:
            return True
        step = p - self.anchor
        sx, sy = step[:, 0], step[:, 1]
        # Squared lengths and the root of the largest only: the same maximum (sqrt is monotone).
        moved = math.sqrt(float((sx * sx + sy * sy).max()))
        # A pair's distance changed by at most |step_a - step_b| <= |step_a - c| + |step_b - c|
        # for any c: with c the middle of the steps, a fleet that moves together (a formation
        # in transit) keeps its UAV pairs however far it flies. Obstacles stay where they are.
        # Column by column: numpy reduces an (N, 2) array along axis 0 thirty times slower.
        ex = sx - 0.5 * (float(sx.max()) + float(sx.min()))
        ey = sy - 0.5 * (float(sy.max()) + float(sy.min()))
        spread = math.sqrt(float((ex * ex + ey * ey).max()))
        return reach_u + 2.0 * spread <= self.reach_u and (
            not self.obstacles or (reach_o + moved <= self.reach_o
                                   and (self.reach_p == 0.0 or reach_p + moved <= self.reach_p)))


def uav_reach(cfg: PlannerConfig, extra: FloatArray) -> float:
    """Centre distance within which a UAV pair repels: r_u + s + the largest growth, within comms."""
    reach = cfg.danger_radius_m + cfg.warning_band_m + (float(extra.max()) if extra.size else 0.0)
    return min(reach, cfg.communication_range_m)


def candidates(
    prev: Candidates | None, cfg: PlannerConfig, geo: ObstacleField, ids: IntArray,
    p: FloatArray, extra: FloatArray,
) -> Candidates:
    """This tick's neighbour candidates: last tick's if nobody moved far, else searched anew."""
    reach_u, reach_o, reach_p = uav_reach(cfg, extra), geo.reach_o, geo.reach_p
    c = prev
    if c is not None and c.serves(ids, p, reach_u, reach_o, reach_p):
        return c
    z = np.zeros(0, dtype=np.int64)
    a = b = i = k = z
    n = p.shape[0]
    if n:
        tree = _tree(p)
        if n >= 2:
            pairs = tree.query_pairs(reach_u + NEIGHBOUR_SKIN_M, output_type="ndarray")
            a, b = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
        if geo.tree is not None:
            # The ndarray form keeps zero distances, so a vehicle on a centre is not lost.
            sdm = tree.sparse_distance_matrix(geo.tree, reach_o + NEIGHBOUR_SKIN_M,
                                              output_type="ndarray")
            i, k = sdm["i"].astype(np.int64), sdm["j"].astype(np.int64)
    c = Candidates(ids.copy(), p.copy(), reach_u + NEIGHBOUR_SKIN_M, a, b,
                   reach_o + NEIGHBOUR_SKIN_M, i, k,
                   geo.tree is not None or geo.index is not None)
    if geo.index is not None and n:
        reach = reach_p + NEIGHBOUR_SKIN_M
        pi, pk = geo.index.polygon_pairs(p, reach)
        fr = geo.index.fence_rows(p, reach)
        c = dataclasses.replace(c, reach_p=reach, pi=pi, pk=pk, fr=fr)
    return c
