"""Repulsion from circles, polygons and the fence ([7]-[8]) and from manned traffic."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.apf.arrays import (
    NO_TARGET,
    BoolArray,
    FloatArray,
    IntArray,
    any_true,
    argmax_per_row,
    join,
    row_norm,
    take_rows,
    true_rows,
    unit_or_spread,
    where_rows,
)
from companion.apf.field import ObstacleField
from companion.apf.neighbours import Candidates
from companion.apf.potentials import clearance_repulsion_magnitude, obstacle_repulsion_magnitude
from companion.config import PlannerConfig, TrafficConfig
from companion.traffic import TrafficTracks, segment_clearance, vertical_gap

TRAFFIC_VERTICAL_MARGIN_M = 10.0  # "descend" goes this far below the protection volume

# The safety filter's constraints from this tick's forces: rows, clearance (m), unit away
# from the hazard, and for traffic the aircraft's own approach speed along it (m/s).
ObstaclePairs = tuple[IntArray, FloatArray, FloatArray]
TrafficPairs = tuple[IntArray, FloatArray, FloatArray, FloatArray]


def obstacle_forces(
    cfg: PlannerConfig, geo: ObstacleField, cand: Candidates, p: FloatArray
) -> tuple[FloatArray, IntArray, FloatArray, FloatArray, ObstaclePairs | None]:
    """Sum of f_o over obstacles, polygons and the fence in range; each vehicle's strongest.

    Returns the force, the strongest obstacle's code (circle k, polygon m + j; the fence is
    never a target), its magnitude, the unit pointing away from it and every pair in range
    (the safety filter's constraints).
    """
    n = p.shape[0]
    f = np.zeros((n, 2))
    best = np.full(n, NO_TARGET, dtype=np.int64)
    best_mag = np.zeros(n)
    best_unit = np.zeros((n, 2))
    obs = geo.obstacles
    rows: list[IntArray] = []
    codes: list[IntArray] = []
    clear: list[FloatArray] = []
    units: list[FloatArray] = []
    mags: list[FloatArray] = []
    if cand.i.size:
        i, k = cand.i, cand.k
        delta = take_rows(p, i) - take_rows(obs.centers, k)
        d = row_norm(delta)
        near = true_rows(d <= geo.reach_o)
        i, k, delta, d = i.take(near), k.take(near), take_rows(delta, near), d.take(near)
        r_k = obs.radii.take(k)
        rows.append(i)
        codes.append(k)
        clear.append(d - r_k)
        units.append(unit_or_spread(delta, d, k))
        mags.append(obstacle_repulsion_magnitude(cfg, d, r_k))
    index = geo.index
    if index is not None and (cand.pi.size or cand.fr.size):
        # Polygons and the fence: the clearance to the boundary drives the clearance form
        # of [7]-[8] (the centre-distance form has no meaning for a polygon).
        c_p, u_p = index.polygon_clearance(take_rows(p, cand.pi), cand.pk)
        c_f, u_f = index.fence_clearance(take_rows(p, cand.fr))
        c_all = np.concatenate([c_p, c_f])
        keep = true_rows(c_all <= cfg.obstacle_warning_band_m)
        r_all = np.concatenate([cand.pi, cand.fr])[keep]
        k_all = np.concatenate([obs.m + cand.pk,
                                np.full(cand.fr.size, obs.m + index.n_polygons)])[keep]
        c_all = c_all[keep]
        rows.append(r_all)
        codes.append(k_all)
        clear.append(c_all)
        units.append(np.concatenate([u_p, u_f])[keep])
        mags.append(clearance_repulsion_magnitude(cfg, c_all))
    if not rows:
        return f, best, best_mag, best_unit, None
    i, k, unit, mag = join(rows), join(codes), join(units), join(mags)
    for c in range(2):
        f[:, c] = np.bincount(i, weights=unit[:, c] * mag, minlength=n)
    fence_code = obs.m + (index.n_polygons if index is not None else 0)
    target = true_rows(k < fence_code) if index is not None and index.has_fence else None
    if target is None:
        best, best_mag = argmax_per_row(i, k, mag, n)
    else:
        best, best_mag = argmax_per_row(i[target], k[target], mag[target], n)
    has = best >= 0
    if any_true(has):
        # The unit of each vehicle's strongest pair (codes are unique per vehicle).
        sel = true_rows(has.take(i) & (k == best.take(i)))
        r_sel = i.take(sel)
        best_unit[r_sel, 0] = unit[:, 0].take(sel)
        best_unit[r_sel, 1] = unit[:, 1].take(sel)
    return f, best, best_mag, best_unit, (i, join(clear), unit)


def push_off_obstacles(
    geo: ObstacleField, p: FloatArray, ids: IntArray, f_u: FloatArray, obs_best: IntArray,
    obs_best_unit: FloatArray,
) -> None:
    """Take off ``f_u`` (in place) its part into each vehicle's strongest obstacle."""
    # Another UAV's push never drives a UAV towards the obstacle it is closest to:
    # the component of f_u into that obstacle is removed (a yielder must not be
    # herded into a danger disk by a non-yielding UAV behind it).
    has = true_rows(obs_best >= 0)
    best = obs_best.take(has)
    circ = best < geo.obstacles.m
    oi = np.where(circ, best, 0)
    away = take_rows(p, has) - (take_rows(geo.obstacles.centers, oi) if geo.obstacles.m
                            else np.zeros((has.size, 2)))
    nrm = unit_or_spread(away, row_norm(away), ids.take(has))
    # A polygon's push direction is its boundary normal (the strongest pair's unit).
    nrm = where_rows(circ, nrm, take_rows(obs_best_unit, has))
    fx, fy = f_u[:, 0].take(has), f_u[:, 1].take(has)
    into = np.minimum(fx * nrm[:, 0] + fy * nrm[:, 1], 0.0)
    f_u[has, 0] = fx - into * nrm[:, 0]
    f_u[has, 1] = fy - into * nrm[:, 1]


@dataclass(frozen=True)
class LevelPairs:
    """(UAV, aircraft) pairs at one level within the traffic band, UAV-major, aircraft in order.

    ``c`` is the clearance to the aircraft's predicted volume (m, negative inside), ``unit``
    the unit away from the volume's nearest point. Built once per tick (level_pairs) for the
    repulsion, the timed-clear test and the conflicts of companion.apf.traffic_exits.
    """

    i: IntArray
    k: IntArray
    c: FloatArray
    unit: FloatArray


def level_pairs(tc: TrafficConfig, tr: TrafficTracks, p: FloatArray, z: FloatArray) -> LevelPairs | None:
    """Every (UAV row, finite aircraft) pair at one level within the band, or None."""
    n = p.shape[0]
    ok = np.asarray(np.isfinite(tr.pos[:, :2]).all(axis=1) & np.isfinite(tr.vel).all(axis=1),
                    dtype=bool)
    kk = true_rows(ok)
    if not kk.size or not n:
        return None
    # Every (UAV, aircraft) pair: K is a handful, so N K stays small.
    i = np.repeat(np.arange(n, dtype=np.int64), kk.size)
    k = np.tile(kk, n)
    a = take_rows(tr.pos[:, :2], k)
    ab = take_rows(tr.vel[:, :2], k) * tr.horizon_s
    d, unit, _ = segment_clearance(take_rows(p, i), a, ab)
    gap = vertical_gap(z[i], tr.pos[k, 2], tr.vel[k, 2] * tr.horizon_s)
    # An aircraft of unknown height is at every height.
    level = np.where(np.isnan(gap), True, gap < tr.protect_v_m)
    c = d - tr.protect_h_m
    near = true_rows(level & (c <= tc.warning_band_m))
    if not near.size:
        return None
    return LevelPairs(i[near], k[near], c[near], take_rows(unit, near))


def traffic_forces(
    cfg: PlannerConfig, tc: TrafficConfig, tr: TrafficTracks, p: FloatArray, z: FloatArray,
    lp: LevelPairs | None = None,
) -> tuple[FloatArray, BoolArray, FloatArray, TrafficPairs | None]:
    """Repulsion from the aircraft's predicted protection volumes; who is inside one.

    The volume of aircraft k is the horizontal capsule of radius protect_h around its
    track over the look-ahead, in the heights the track spans plus protect_v. Its
    clearance drives the clearance form of [7]-[8] with every length scaled by the ratio
    of the bands (the traffic band is wider: an aircraft closes at 60 m/s, not 0). Also
    returns the safety filter's constraints. Returns the force (N, 2), inside (N,), the
    height (N,) below every volume a UAV is inside (for the "descend" action) and the pairs.
    ``lp``: this tick's level_pairs, if already built.
    """
    n = p.shape[0]
    f = np.zeros((n, 2))
    inside = np.zeros(n, dtype=bool)
    z_below = np.full(n, np.inf)
    if lp is None:
        lp = level_pairs(tc, tr, p, z)
    if lp is None:
        return f, inside, z_below, None
    i, k, c, unit = lp.i, lp.k, lp.c, lp.unit
    z0 = tr.pos[k, 2]
    scale = cfg.obstacle_warning_band_m / tc.warning_band_m
    mag = clearance_repulsion_magnitude(cfg, c * scale)
    for col in range(2):
        f[:, col] = np.bincount(i, weights=unit[:, col] * mag, minlength=n)
    vt = take_rows(tr.vel[:, :2], k)
    approach = np.maximum(vt[:, 0] * unit[:, 0] + vt[:, 1] * unit[:, 1], 0.0)
    pairs = (i, c, unit, approach)
    inn = c <= 0.0
    inside[i[inn]] = True
    low = np.minimum(z0, z0 + tr.vel[k, 2] * tr.horizon_s)
    floor = np.where(np.isnan(low), np.inf, low - tr.protect_v_m - TRAFFIC_VERTICAL_MARGIN_M)
    np.minimum.at(z_below, i[inn], floor[inn])
    return f, inside, z_below, pairs

