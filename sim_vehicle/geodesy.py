"""Mission ENU -> WGS-84 for the telemetry hot path (exact, closed form, scalar math).

GLOBAL_POSITION_INT and GPS_RAW_INT need lat/lon/alt of every vehicle several times a
second; pymap3d's scalar `enu2geodetic` costs ~100 us a call (numpy on scalars), half of
the emulator's CPU. `EnuToGeodetic` does the same two exact steps with `math`: ENU ->
ECEF (a rotation about the origin) and ECEF -> geodetic by Vermeille's closed form
(J. Geodesy 76, 2002), exact to well under a millimetre near the Earth's surface.
tests/sim_vehicle/test_geodesy.py checks it against pymap3d. The inverse (rare: command
positions) stays with pymap3d in telemetry.py.
"""

from __future__ import annotations

import math

A_M = 6378137.0  # WGS-84 semi-major axis
F = 1.0 / 298.257223563
E2 = F * (2.0 - F)
E4 = E2 * E2


class EnuToGeodetic:
    """Converter for one ENU origin (lat0_deg, lon0_deg, h0_m)."""

    def __init__(self, lat0_deg: float, lon0_deg: float, h0_m: float) -> None:
        phi, lam = math.radians(lat0_deg), math.radians(lon0_deg)
        sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
        n = A_M / math.sqrt(1.0 - E2 * sp * sp)
        self._x0 = (n + h0_m) * cp * cl
        self._y0 = (n + h0_m) * cp * sl
        self._z0 = (n * (1.0 - E2) + h0_m) * sp
        self._r = (-sl, -sp * cl, cp * cl, cl, -sp * sl, cp * sl, cp, sp)

    def __call__(self, e_m: float, n_m: float, u_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, h_m) of the ENU point (east, north, up) in metres."""
        r0, r1, r2, r3, r4, r5, r6, r7 = self._r
        x = self._x0 + r0 * e_m + r1 * n_m + r2 * u_m
        y = self._y0 + r3 * e_m + r4 * n_m + r5 * u_m
        z = self._z0 + r6 * n_m + r7 * u_m
        return ecef_to_geodetic(x, y, z)


def ecef_to_geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Vermeille (2002): ECEF metres -> (lat_deg, lon_deg, h_m), no iteration."""
    rho2 = x * x + y * y
    p = rho2 / (A_M * A_M)
    q = (1.0 - E2) * z * z / (A_M * A_M)
    r = (p + q - E4) / 6.0
    s = E4 * p * q / (4.0 * r * r * r)
    t = (1.0 + s + math.sqrt(s * (2.0 + s))) ** (1.0 / 3.0)
    u = r * (1.0 + t + 1.0 / t)
    v = math.sqrt(u * u + E4 * q)
    w = E2 * (u + v - q) / (2.0 * v)
    k = math.sqrt(u + v + w * w) - w
    rho = math.sqrt(rho2)
    d = k * rho / (k + E2)
    dz = math.sqrt(d * d + z * z)
    lat = 2.0 * math.atan2(z, d + dz)
    lon = math.atan2(y, x)
    h = (k + E2 - 1.0) / k * dz
    return math.degrees(lat), math.degrees(lon), h
