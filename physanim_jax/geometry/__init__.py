"""Geometry: quaternions (`quat`, the one rotation convention) and planar root offsets (`planar`)."""
