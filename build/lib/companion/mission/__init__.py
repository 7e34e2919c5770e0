"""Missions: the MAVLink mission protocol (sans-IO), items to routes and fences, route progress."""
