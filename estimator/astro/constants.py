"""Physical constants (SI) shared by every module."""

MU_EARTH = 3.986004415e14
"""Earth's gravitational parameter μe, m³/s² (EGM2008)."""

R_EARTH = 6378136.3
"""Reference radius of the EGM2008 geopotential, m."""

OMEGA_EARTH = 7.292115e-5
"""Earth's rotation rate ωe, rad/s (IERS conventional value)."""

WGS84_A = 6378137.0
"""WGS-84 semi-major axis, m (geodetic conversions)."""

WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
