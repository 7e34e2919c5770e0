"""The daemon's status surfaces: `companion status`, the live map and Prometheus metrics."""
