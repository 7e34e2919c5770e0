"""The magnitudes and potentials of the APF's equations [4]-[8] (docs/apf-spec.md): pure numpy."""

from __future__ import annotations

import numpy as np

from companion.apf.arrays import EPS, FloatArray, row_norm, scale_rows
from companion.config import PlannerConfig


def attraction(cfg: PlannerConfig, p: FloatArray, g: FloatArray) -> FloatArray:
    """f_a of [4]: k_a (g - p) inside r_g, constant magnitude k_a r_g outside."""
    dg = g - p
    return attraction_toward(cfg, dg, row_norm(dg))


def attraction_toward(cfg: PlannerConfig, dg: FloatArray, d: FloatArray) -> FloatArray:
    """f_a of [4] from the vectors to the goals and their lengths."""
    far = d > cfg.goal_radius_m
    scale = np.where(far, cfg.goal_radius_m / np.maximum(d, EPS), 1.0)
    return scale_rows(cfg.attraction_gain_per_s * dg, scale)


def uav_repulsion_magnitude(
    cfg: PlannerConfig, d: FloatArray, r: FloatArray | float, band: FloatArray | None = None
) -> FloatArray:
    """|f_ij| of [6] for centre distances d and danger radii r (R = r + s); capped, finite.

    ``r`` may be one radius for all pairs (m): the terms in r and R alone are then scalars.
    """
    R = r + (cfg.warning_band_m if band is None else band)
    D = d * d
    cap = cfg.max_repulsion_mps
    num: FloatArray | float
    if cfg.uav_repulsion_form == "corrected":
        # f_ij = 4 k_r (R^2 - r^2)(R^2 - D) / (D - r^2)^3 * (p_i - p_j): Stipanovic et al.
        num = 4.0 * cfg.uav_repulsion_gain_m2ps * (R * R - r * r) * (R * R - D) * d
        x = np.maximum(D - r * r, EPS)
        den = x * x * x  # not x ** 3: pow costs several times the two products
    else:
        # As printed: k_r (R^2 - r^2) / (d^3 - R^3), infinite at the OUTER edge d = R.
        num = cfg.uav_repulsion_gain_m2ps * (R * R - r * r)
        den = np.maximum(np.abs(d**3 - R**3), EPS)
    out: FloatArray = np.where(d <= r, cap, np.where(d <= R, np.minimum(num / den, cap), 0.0))
    return out


def uav_potential(cfg: PlannerConfig, d: FloatArray, r: FloatArray) -> FloatArray:
    """U_ij of [5] (corrected form): k_r ((D - R^2)/(D - r^2))^2 inside the ring, else 0."""
    R = r + cfg.warning_band_m
    D = d * d
    ring = (d > r) & (d <= R)
    u = cfg.uav_repulsion_gain_m2ps * ((D - R * R) / np.maximum(D - r * r, EPS)) ** 2
    return np.where(ring, u, 0.0)


def obstacle_repulsion_magnitude(
    cfg: PlannerConfig, d: FloatArray, r_o: FloatArray
) -> FloatArray:
    """|f_o| of [8] at centre distance d from obstacles of radius r_o; capped, finite."""
    t = cfg.obstacle_warning_band_m
    k = cfg.obstacle_repulsion_gain_m4ps
    if cfg.obstacle_form == "clearance":
        # c = d - r_o: f = k (1/c - 1/t) / c^2, infinite as c -> 0 (the default, see spec).
        c = d - r_o
        cc = np.maximum(c, EPS)
        val = np.minimum(k * (1.0 / cc - 1.0 / t) / (cc * cc), cfg.max_repulsion_mps)
        out: FloatArray = np.where(c > t, 0.0, np.where(c <= 0.0, cfg.max_repulsion_mps, val))
    else:
        out = np.zeros_like(d)
        # As printed: rho = r_o + t, f = k (1/d - 1/rho) / d^2, finite at the danger edge.
        rho = r_o + t
        ring = d <= rho
        dd = np.maximum(d, EPS)
        val = k * (1.0 / dd - 1.0 / rho) / (dd * dd)
        out[ring] = np.minimum(val[ring], cfg.max_repulsion_mps)
    return out


def clearance_repulsion_magnitude(cfg: PlannerConfig, c: FloatArray) -> FloatArray:
    """|f_o| of [8] in the clearance form for clearances c (negative: inside); capped, finite."""
    t = cfg.obstacle_warning_band_m
    k = cfg.obstacle_repulsion_gain_m4ps
    cc = np.maximum(c, EPS)
    val = np.minimum(k * (1.0 / cc - 1.0 / t) / (cc * cc), cfg.max_repulsion_mps)
    out: FloatArray = np.where(c > t, 0.0, np.where(c <= 0.0, cfg.max_repulsion_mps, val))
    return out


def obstacle_potential(cfg: PlannerConfig, d: FloatArray, r_o: FloatArray) -> FloatArray:
    """U_o of [7]: 1/2 k_r (1/x - 1/b)^2 with x, b = clearance, t (default) or d, rho (paper)."""
    t = cfg.obstacle_warning_band_m
    k = cfg.obstacle_repulsion_gain_m4ps
    if cfg.obstacle_form == "clearance":
        x, b = d - r_o, np.full_like(d, t)
        inside = (x > 0.0) & (x <= b)
    else:
        x, b = d, r_o + t
        inside = (x > 0.0) & (x <= b)
    u = 0.5 * k * (1.0 / np.maximum(x, EPS) - 1.0 / b) ** 2
    return np.where(inside, u, 0.0)
