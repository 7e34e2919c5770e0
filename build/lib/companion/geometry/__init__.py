"""Polygons, the fence and the global guide (shapely inside; numpy arrays at the boundary)."""
