"""Frames of the vehicle link: geodetic <-> mission ENU, and ENU <-> NED vectors.

Owns the one place where positions change frame. The mission frame is ENU (x east,
y north, z up, metres) around the scenario origin; MAVLink speaks NED (north, east,
down) for local vectors and WGS-84 geodetic (lat, lon, altitude AMSL) for global
positions. Geodesy is pymap3d's (geodetic2enu / enu2geodetic on WGS-84), never
hand-written. ENU and NED vectors are distinct NamedTuple types with distinct field
names, so the two can never be mixed silently.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import pymap3d


class VecEnu(NamedTuple):
    """A vector in the mission ENU frame (position m, or velocity m/s)."""

    east: float
    north: float
    up: float


class VecNed(NamedTuple):
    """A vector in a local NED frame (position m, or velocity m/s)."""

    north: float
    east: float
    down: float


class Geodetic(NamedTuple):
    """A WGS-84 position: latitude/longitude in degrees, altitude AMSL in metres."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def enu_to_ned(v: VecEnu) -> VecNed:
    """(x_e, y_n, z_u) -> (n, e, d) = (y, x, -z)."""
    if not isinstance(v, VecEnu):
        raise TypeError(f"enu_to_ned needs a VecEnu, got {type(v).__name__}")
    return VecNed(north=v.north, east=v.east, down=-v.up)


def ned_to_enu(v: VecNed) -> VecEnu:
    """(n, e, d) -> (x_e, y_n, z_u) = (e, n, -d)."""
    if not isinstance(v, VecNed):
        raise TypeError(f"ned_to_enu needs a VecNed, got {type(v).__name__}")
    return VecEnu(east=v.east, north=v.north, up=-v.down)


def _check_origin(origin: Geodetic) -> None:
    if not (-90.0 <= origin.lat_deg <= 90.0) or not math.isfinite(origin.lon_deg):
        raise ValueError(f"frames: origin {origin} is not a valid WGS-84 position")


def geodetic_to_enu(pos: Geodetic, origin: Geodetic) -> VecEnu:
    """Position (lat, lon, alt AMSL) -> mission ENU metres around `origin`."""
    _check_origin(origin)
    e, n, u = pymap3d.geodetic2enu(
        pos.lat_deg, pos.lon_deg, pos.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return VecEnu(float(e), float(n), float(u))


def enu_to_geodetic(p: VecEnu, origin: Geodetic) -> Geodetic:
    """Mission ENU metres around `origin` -> (lat, lon, alt AMSL)."""
    _check_origin(origin)
    lat, lon, alt = pymap3d.enu2geodetic(
        p.east, p.north, p.up, origin.lat_deg, origin.lon_deg, origin.alt_m
    )
    return Geodetic(float(lat), float(lon), float(alt))


def global_position_int_to_enu(
    lat_e7: int, lon_e7: int, alt_mm: int, origin: Geodetic
) -> VecEnu:
    """GLOBAL_POSITION_INT fields (degE7, degE7, mm AMSL) -> mission ENU metres."""
    return geodetic_to_enu(Geodetic(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3), origin)


def heading_deg_from_enu(v: VecEnu) -> float:
    """Compass heading (0 = north, clockwise, [0, 360)) of the horizontal part of `v`."""
    return math.degrees(math.atan2(v.east, v.north)) % 360.0
