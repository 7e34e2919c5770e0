"""companion: MAVLink companion-computer service for APF collision avoidance in UAV swarms."""

__version__ = "0.1.0"
