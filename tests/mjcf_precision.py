"""How closely a compiled ragdoll model matches the numbers it was built from.

The ragdoll's model is compiled from its MJCF text (so an engine loading the sidecar's MJCF
simulates what was trained), and MuJoCo's XML writer keeps six significant digits.
"""

RTOL = 1e-5
"""Relative: one rounded number (5e-6 at worst), or a product of a few (inertia, gains)."""
VOLUME_RTOL = 3e-5
"""Relative, for a collider's mass: a volume multiplies three rounded sizes."""
ATOL_M = 1e-5
"""Absolute, metres or radians: positions composed down a chain of rounded offsets and angles."""
