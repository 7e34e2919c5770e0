"""Prometheus metrics, collected at scrape time from counters the daemon keeps anyway.

Nothing is observed inside the control tick: the tick-duration histogram is built from the
daemon's ring of tick times (the ticks since the previous scrape), everything else is read
from its counters when Prometheus asks.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric
from prometheus_client.registry import Collector, CollectorRegistry

from companion.ports import DaemonCounters, MetricsSource
from companion.status.view import SafetyWindow

# Tick compute time buckets (s): the 100 ms period at 10 Hz, the 20 ms p99 target below it.
TICK_BUCKETS_S = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5)


class DaemonCollector(Collector):
    """Every companion_* metric, read from the core's counters at each scrape."""

    def __init__(self, source: MetricsSource, safety: SafetyWindow | None,
                 window_s: float, clock: Callable[[], float]) -> None:
        self.source = source
        self.safety = safety
        self.window_s = window_s
        self.clock = clock
        self._bucket_counts = np.zeros(len(TICK_BUCKETS_S) + 1, dtype=np.int64)
        self._sum_s = 0.0
        self._seen_ticks = 0

    def _tick_histogram(self, core: DaemonCounters) -> HistogramMetricFamily:
        ring = core.tick_s
        new = min(core.ticks - self._seen_ticks, len(ring))
        self._seen_ticks = core.ticks
        if new > 0:
            samples = np.array([ring[-k] for k in range(new, 0, -1)])
            idx = np.searchsorted(np.array(TICK_BUCKETS_S), samples, side="left")
            self._bucket_counts += np.bincount(idx, minlength=len(TICK_BUCKETS_S) + 1)
            self._sum_s += float(samples.sum())
        cum = np.cumsum(self._bucket_counts).tolist()
        buckets = [(f"{b:g}", float(c)) for b, c in zip(TICK_BUCKETS_S, cum, strict=False)]
        buckets.append(("+Inf", float(cum[-1])))
        return HistogramMetricFamily(
            "companion_tick_seconds", "Control tick compute time (link states, planner, setpoints).",
            buckets=buckets, sum_value=self._sum_s)

    def collect(self) -> Iterator[Metric]:
        """The metrics, now."""
        core = self.source.counters(self.clock())
        yield self._tick_histogram(core)
        yield CounterMetricFamily("companion_ticks", "Control ticks run.", value=core.ticks)
        yield CounterMetricFamily("companion_tick_overruns",
                                  "Ticks that finished after the next one was due.",
                                  value=core.overruns)
        states = GaugeMetricFamily("companion_vehicles", "Configured vehicles by link state.",
                                   labels=["state"])
        commanded = core.commanded
        for s, n in core.vehicles_by_state.items():
            states.add_metric([s], n)
        yield states
        yield GaugeMetricFamily("companion_vehicles_commanded",
                                "Vehicles that got a setpoint in the last second.", value=commanded)
        yield CounterMetricFamily("companion_setpoints_sent", "Velocity setpoints sent.",
                                  value=core.setpoints_sent)
        reasons = core.rejected.copy()
        reasons.update({"bad_crc": core.bad_crc, "unknown_message_id": core.unknown_id,
                        "ingress_over_budget": core.ingress_dropped})
        rej = CounterMetricFamily("companion_rejected_messages",
                                  "MAVLink input refused, by reason.", labels=["reason"])
        for reason, n in sorted(reasons.items()):
            rej.add_metric([reason], n)
        yield rej
        yield CounterMetricFamily("companion_frames_received", "MAVLink frames parsed.",
                                  value=core.frames)
        if self.safety is not None:
            sep, clear = self.safety.minimum()
            w = f"over the last {self.window_s:g} s (sampled), +Inf: none"
            yield GaugeMetricFamily("companion_min_separation_meters",
                                    f"Smallest horizontal distance between two live vehicles {w}.",
                                    value=sep)
            yield GaugeMetricFamily("companion_min_obstacle_clearance_meters",
                                    f"Smallest distance from a live vehicle to an obstacle's danger "
                                    f"disk {w}.", value=clear)
        sw = core.swarm
        if sw is not None:
            yield GaugeMetricFamily("companion_swarm_connected", "1 while the MQTT broker is up.",
                                    value=1.0 if sw.connected else 0.0)
            yield GaugeMetricFamily("companion_swarm_neighbours",
                                    "Other aircraft whose state is held (MQTT).", value=sw.neighbours)
            yield GaugeMetricFamily("companion_swarm_braking_vehicles",
                                    "Own vehicles braking for lack of neighbour state.",
                                    value=sw.braking)
            yield CounterMetricFamily("companion_swarm_states_published",
                                      "Own states published.", value=sw.published)
            yield CounterMetricFamily("companion_swarm_states_dropped",
                                      "Own states dropped (broker down).", value=sw.dropped)
            yield CounterMetricFamily("companion_swarm_states_accepted",
                                      "Neighbour states accepted.", value=sw.accepted)
            srej = CounterMetricFamily("companion_swarm_states_rejected",
                                       "Neighbour states refused, by reason.", labels=["reason"])
            for reason, n in sorted(sw.rejected.items()):
                srej.add_metric([reason], n)
            yield srej
            if sw.commands_answered is not None:
                yield CounterMetricFamily("companion_swarm_commands_answered",
                                          "MQTT commands answered on a result topic.",
                                          value=sw.commands_answered)
                crej = CounterMetricFamily("companion_swarm_commands_refused",
                                           "MQTT command payloads refused, by reason.",
                                           labels=["reason"])
                for reason, n in sorted(sw.commands_rejected.items()):
                    crej.add_metric([reason], n)
                yield crej


def registry_for(collector: DaemonCollector) -> CollectorRegistry:
    """A registry with only the daemon's metrics (no process or platform collectors)."""
    reg = CollectorRegistry(auto_describe=False)
    reg.register(collector)
    return reg
