"""[planner] and [adsb]: the APF gains and the manned-traffic rules, validated."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

from companion.config.reader import Reader

ObstacleForm = Literal["clearance", "paper"]
UavRepulsionForm = Literal["corrected", "paper"]
YieldRule = Literal["shorter-path", "symmetric"]
TrafficAction = Literal["descend", "hold"]


@dataclass(frozen=True)
class PlannerConfig:
    """Every planner parameter of the spec; defaults are the paper's Table 1 where it has one."""

    danger_radius_m: float = 15.0  # r_u
    warning_band_m: float = 100.0  # s: warning ring r_u < d <= r_u + s
    obstacle_warning_band_m: float = 50.0  # t: warning ring r_o < d <= r_o + t
    goal_radius_m: float = 50.0  # r_g
    min_speed_mps: float = 5.0  # v_min
    max_speed_mps: float = 10.0  # v_max
    max_accel_mps2: float = 3.0  # a
    max_turn_deg: float = 30.0  # phi, per second of flight
    brake_angle_deg: float = 60.0  # resultant this far off the heading: v_min released, brake
    attraction_gain_per_s: float = 0.2  # k_a; k_a * r_g = v_max asks for cruise far away
    uav_repulsion_gain_m2ps: float = 30.0  # k_r of [5]-[6] (corrected form)
    obstacle_repulsion_gain_m4ps: float = 20000.0  # k_r of [7]-[8]
    max_repulsion_mps: float = 100.0  # cap inside a danger radius: never NaN or infinite
    obstacle_form: ObstacleForm = "clearance"
    uav_repulsion_form: UavRepulsionForm = "corrected"  # [5]-[6] as Stipanovic, or as printed
    yield_rule: YieldRule = "shorter-path"
    yield_tie_m: float = 1.0  # |s_i - s_j| below this is a tie: the lower system id yields
    mutual_yield_distance_m: float = 20.0  # below this both UAVs yield (0 disables)
    mutual_yield_time_s: float = 4.0  # closest approach inside r_u sooner than this: both yield
    goal_fade: bool = True  # repulsion fades near the own goal (not when tight)
    settling_band_m: float = 0.0  # UAV warning band of a pair settling on goals (0: s, the default)
    obstacle_priority: bool = True  # no UAV push towards the nearest obstacle
    floor_in_free_flight_only: bool = True  # v_min only while nothing repels
    predictive_repulsion: bool = True  # push along the predicted miss vector, not the line now
    safety_filter: bool = True  # speed along the heading capped by the stopping distance
    safety_non_yielders: bool = True  # the filter holds non-yielders to the stopping room too
    safety_slide: bool = True  # the filter trims only the closing part: blocked UAVs slide aside
    safety_slide_scaled: bool = True  # ... trimmed at v_max where several allowances bind at once
    safety_decel_mps2: float = 1.5  # braking assumed by the filter (below a: the vehicle lags)
    safety_margin_m: float = 6.0  # the filter stops this far outside a danger radius
    safety_lag_s: float = 1.0  # response lag of the vehicle's velocity loop the filter allows for
    # Giving way (docs/tuning.md): keep these together.
    velocity_yield: bool = True  # in transit the yielder takes the smallest velocity change
    yield_margin_m: float = 15.0  # ... that keeps the pair this far outside the tight distance
    yield_horizon_s: float = 10.0  # ... over conflicts this far ahead
    # A UAV whose line crosses an aircraft's predicted volume waits at its edge for the
    # aircraft to pass, where that is sooner than flying round it (docs/tuning.md).
    traffic_wait: bool = True
    # Only aircraft whose timed closest approach to a UAV's course comes within the volume
    # plus the band act on it; one whose leg enters the corridor flies to the cheapest point
    # this far outside the corridor's edge and holds there until the aircraft is past.
    traffic_timed: bool = True
    traffic_exit_margin_m: float = 40.0
    escape_enabled: bool = True  # Algorithm 2
    escape_tolerance_deg: float = 20.0  # f_a and f_o opposite within this of 180 deg
    escape_min_resultant_mps: float = 0.5  # a resultant this small is a stall
    stall_window_s: float = 5.0
    stall_min_progress_m: float = 2.0
    arrival_tolerance_m: float = 2.0
    communication_range_m: float = 2000.0
    turn_energy_weight_m_per_rad: float = 1.0  # w of the energy E = path + w * turn
    vertical_gain_per_s: float = 0.5  # altitude hold towards the goal's altitude
    max_climb_mps: float = 2.0
    tick_rate_hz: float = 10.0
    # Global guide and goal settling (docs/tuning.md): keep these together.
    global_guide: bool = True  # attraction towards the next visibility-graph route point in sight
    guide_margin_m: float = 20.0  # routes keep this far outside every danger disk and polygon
    settle_right_of_way: bool = True  # a UAV settling on its goal does not yield to one further out
    aside_distance_m: float = 21.5  # ... and the settled UAV steps aside from a passer within this
    goal_give_way: bool = True  # near the goals too: give-way, tight within r_u + margin, step aside
    goal_tight_margin_m: float = 5.0  # ... the pair tight within r_u + this there
    overdue_after_s: float = 30.0  # no progress for this long: right of way (0 disables)
    overdue_release_m: float = 100.0  # ... until this much nearer than its best then
    # The third dimension (docs/tuning.md): keep these together.
    vertical_danger_band_m: float = 10.0  # a pair is in danger if |dz| is below this too
    vertical_warning_band_m: float = 10.0  # UAV pairs repel within band + this of height
    min_altitude_m: float = -1e4  # altitude hold floor (ENU up, metres); default: none
    max_altitude_m: float = 1e5  # altitude hold ceiling (the fence's ceiling lowers it)

    @property
    def max_turn_rad(self) -> float:
        """Phi in radians (per second)."""
        return math.radians(self.max_turn_deg)


@dataclass(frozen=True)
class TrafficConfig:
    """`[adsb]`: manned traffic as moving obstacles (defaults as ArduPilot's AP_Avoidance)."""

    enabled: bool = True
    protect_horizontal_m: float = 300.0  # AVD_F_DIST_XY
    protect_vertical_m: float = 100.0  # AVD_F_DIST_Z
    # The predicted track's length in time: ArduPilot's AVD_F_TIME is 30 s, too short for a
    # UAV at 10 m/s to leave a 300 m volume's path (docs/tuning.md, "Manned traffic").
    lookahead_s: float = 90.0
    timeout_s: float = 5.0  # a report older than this (tslc plus our own age) is dropped
    warning_band_m: float = 200.0  # the repulsion ring outside the protection volume
    action: TrafficAction = "descend"  # inside the predicted volume: descend, or hold
    # ADSB_VEHICLE asked of each autopilot on the daemon's link (SET_MESSAGE_INTERVAL #246):
    # ArduCopter sends none until asked (its MAVn_ADSB rate is 0) and sends one aircraft of its
    # list per message and each aircraft at most once a second (measured on ArduCopter SITL):
    # 25 Hz keeps every aircraft of its default list (ADSB_LIST_MAX 25) at 1 Hz, and it costs
    # no more than the aircraft there are.
    stream_rate_hz: float = 25.0


def read_planner(r: Reader | None) -> PlannerConfig:
    d = PlannerConfig()
    if r is None:
        return d
    p = PlannerConfig(
        danger_radius_m=r.number("danger_radius_m", d.danger_radius_m, lo=0.0, lo_open=True),
        warning_band_m=r.number("warning_band_m", d.warning_band_m, lo=0.0, lo_open=True),
        obstacle_warning_band_m=r.number(
            "obstacle_warning_band_m", d.obstacle_warning_band_m, lo=0.0, lo_open=True
        ),
        goal_radius_m=r.number("goal_radius_m", d.goal_radius_m, lo=0.0, lo_open=True),
        min_speed_mps=r.number("min_speed_mps", d.min_speed_mps, lo=0.0),
        max_speed_mps=r.number("max_speed_mps", d.max_speed_mps, lo=0.0, lo_open=True, hi=100.0),
        max_accel_mps2=r.number("max_accel_mps2", d.max_accel_mps2, lo=0.0, lo_open=True),
        max_turn_deg=r.number("max_turn_deg", d.max_turn_deg, lo=0.0, lo_open=True, hi=180.0),
        brake_angle_deg=r.number("brake_angle_deg", d.brake_angle_deg, lo=0.0, hi=180.0),
        attraction_gain_per_s=r.number(
            "attraction_gain_per_s", d.attraction_gain_per_s, lo=0.0, lo_open=True
        ),
        uav_repulsion_gain_m2ps=r.number(
            "uav_repulsion_gain_m2ps", d.uav_repulsion_gain_m2ps, lo=0.0
        ),
        obstacle_repulsion_gain_m4ps=r.number(
            "obstacle_repulsion_gain_m4ps", d.obstacle_repulsion_gain_m4ps, lo=0.0
        ),
        max_repulsion_mps=r.number("max_repulsion_mps", d.max_repulsion_mps, lo=0.0, lo_open=True),
        obstacle_form=r.choice("obstacle_form", d.obstacle_form, ("clearance", "paper")),
        uav_repulsion_form=r.choice(
            "uav_repulsion_form", d.uav_repulsion_form, ("corrected", "paper")
        ),
        yield_rule=r.choice("yield_rule", d.yield_rule, ("shorter-path", "symmetric")),
        yield_tie_m=r.number("yield_tie_m", d.yield_tie_m, lo=0.0),
        mutual_yield_distance_m=r.number(
            "mutual_yield_distance_m", d.mutual_yield_distance_m, lo=0.0
        ),
        mutual_yield_time_s=r.number("mutual_yield_time_s", d.mutual_yield_time_s, lo=0.0),
        goal_fade=r.boolean("goal_fade", d.goal_fade),
        settling_band_m=r.number("settling_band_m", d.settling_band_m, lo=0.0),
        obstacle_priority=r.boolean("obstacle_priority", d.obstacle_priority),
        floor_in_free_flight_only=r.boolean("floor_in_free_flight_only", d.floor_in_free_flight_only),
        predictive_repulsion=r.boolean("predictive_repulsion", d.predictive_repulsion),
        safety_filter=r.boolean("safety_filter", d.safety_filter),
        safety_non_yielders=r.boolean("safety_non_yielders", d.safety_non_yielders),
        safety_slide=r.boolean("safety_slide", d.safety_slide),
        safety_slide_scaled=r.boolean("safety_slide_scaled", d.safety_slide_scaled),
        safety_decel_mps2=r.number("safety_decel_mps2", d.safety_decel_mps2, lo=0.0, lo_open=True),
        safety_margin_m=r.number("safety_margin_m", d.safety_margin_m, lo=0.0),
        safety_lag_s=r.number("safety_lag_s", d.safety_lag_s, lo=0.0, hi=10.0),
        velocity_yield=r.boolean("velocity_yield", d.velocity_yield),
        yield_margin_m=r.number("yield_margin_m", d.yield_margin_m, lo=0.0, hi=1000.0),
        yield_horizon_s=r.number("yield_horizon_s", d.yield_horizon_s, lo=0.0, lo_open=True,
                                 hi=600.0),
        traffic_wait=r.boolean("traffic_wait", d.traffic_wait),
        traffic_timed=r.boolean("traffic_timed", d.traffic_timed),
        traffic_exit_margin_m=r.number("traffic_exit_margin_m", d.traffic_exit_margin_m, lo=0.0,
                                       hi=10000.0),
        escape_enabled=r.boolean("escape_enabled", d.escape_enabled),
        escape_tolerance_deg=r.number("escape_tolerance_deg", d.escape_tolerance_deg, lo=0.0, hi=90.0),
        escape_min_resultant_mps=r.number(
            "escape_min_resultant_mps", d.escape_min_resultant_mps, lo=0.0
        ),
        stall_window_s=r.number("stall_window_s", d.stall_window_s, lo=0.0, lo_open=True),
        stall_min_progress_m=r.number(
            "stall_min_progress_m", d.stall_min_progress_m, lo=0.0
        ),
        arrival_tolerance_m=r.number("arrival_tolerance_m", d.arrival_tolerance_m, lo=0.0, lo_open=True),
        communication_range_m=r.number(
            "communication_range_m", d.communication_range_m, lo=0.0, lo_open=True
        ),
        turn_energy_weight_m_per_rad=r.number(
            "turn_energy_weight_m_per_rad", d.turn_energy_weight_m_per_rad, lo=0.0
        ),
        vertical_gain_per_s=r.number("vertical_gain_per_s", d.vertical_gain_per_s, lo=0.0, lo_open=True),
        max_climb_mps=r.number("max_climb_mps", d.max_climb_mps, lo=0.0, lo_open=True),
        tick_rate_hz=r.number("tick_rate_hz", d.tick_rate_hz, lo=1.0, hi=100.0),
    )
    p = _guide_keys(r, p)
    p = _vertical_keys(r, p)
    if p.min_speed_mps > p.max_speed_mps:
        r.error(
            "min_speed_mps",
            f"expected min_speed_mps <= max_speed_mps ({p.max_speed_mps:g}), got {p.min_speed_mps:g}",
        )
    r.done()
    return p


def _guide_keys(r: Reader, p: PlannerConfig) -> PlannerConfig:
    """The global guide's and goal settling's planner keys."""
    return dataclasses.replace(
        p,
        global_guide=r.boolean("global_guide", p.global_guide),
        guide_margin_m=r.number("guide_margin_m", p.guide_margin_m, lo=0.0, hi=1000.0),
        settle_right_of_way=r.boolean("settle_right_of_way", p.settle_right_of_way),
        aside_distance_m=r.number("aside_distance_m", p.aside_distance_m, lo=0.0, hi=1000.0),
        goal_give_way=r.boolean("goal_give_way", p.goal_give_way),
        goal_tight_margin_m=r.number("goal_tight_margin_m", p.goal_tight_margin_m, lo=0.0,
                                     hi=1000.0),
        overdue_after_s=r.number("overdue_after_s", p.overdue_after_s, lo=0.0),
        overdue_release_m=r.number("overdue_release_m", p.overdue_release_m, lo=0.0),
    )


def _vertical_keys(r: Reader, p: PlannerConfig) -> PlannerConfig:
    """The third dimension's planner keys: vertical bands and the altitude limits."""
    out = dataclasses.replace(
        p,
        vertical_danger_band_m=r.number("vertical_danger_band_m", p.vertical_danger_band_m,
                                        lo=0.0, lo_open=True),
        vertical_warning_band_m=r.number("vertical_warning_band_m", p.vertical_warning_band_m,
                                         lo=0.0),
        min_altitude_m=r.number("min_altitude_m", p.min_altitude_m, lo=-1e4, hi=1e5),
        max_altitude_m=r.number("max_altitude_m", p.max_altitude_m, lo=-1e4, hi=1e5),
    )
    if out.min_altitude_m > out.max_altitude_m:
        r.error("min_altitude_m", f"expected <= max_altitude_m ({out.max_altitude_m:g}), "
                f"got {out.min_altitude_m:g}")
    return out


def read_adsb(r: Reader | None) -> TrafficConfig:
    """`[adsb]`: how manned traffic is avoided."""
    d = TrafficConfig()
    if r is None:
        return d
    c = TrafficConfig(
        enabled=r.boolean("enabled", d.enabled),
        protect_horizontal_m=r.number("protect_horizontal_m", d.protect_horizontal_m,
                                      lo=0.0, lo_open=True, hi=1e5),
        protect_vertical_m=r.number("protect_vertical_m", d.protect_vertical_m,
                                    lo=0.0, lo_open=True, hi=1e5),
        lookahead_s=r.number("lookahead_s", d.lookahead_s, lo=0.0, hi=600.0),
        timeout_s=r.number("timeout_s", d.timeout_s, lo=0.0, lo_open=True, hi=600.0),
        warning_band_m=r.number("warning_band_m", d.warning_band_m, lo=0.0, lo_open=True,
                                hi=1e5),
        action=r.choice("action", d.action, ("descend", "hold")),
        stream_rate_hz=r.number("stream_rate_hz", d.stream_rate_hz, lo=0.0, lo_open=True, hi=100.0),
    )
    r.done()
    return c
