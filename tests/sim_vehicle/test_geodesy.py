"""The closed-form ENU -> geodetic of sim_vehicle.geodesy agrees with pymap3d."""

import numpy as np
import pymap3d
import pytest

from sim_vehicle.geodesy import EnuToGeodetic


@pytest.mark.parametrize("origin", [(47.397742, 8.545594, 488.0), (-33.9, 151.2, 20.0),
                                    (0.0, 0.0, 0.0), (78.2, 15.6, 5.0), (40.0, -179.99, 100.0)])
def test_matches_pymap3d_to_a_millimetre(origin):
    conv = EnuToGeodetic(*origin)
    rng = np.random.default_rng(1)
    for e, n, u in np.column_stack([rng.uniform(-20_000, 20_000, (200, 2)),
                                    rng.uniform(-500, 5000, 200)]):
        lat, lon, h = conv(e, n, u)
        lat_r, lon_r, h_r = pymap3d.enu2geodetic(e, n, u, *origin)
        back = pymap3d.geodetic2enu(lat, lon, h, *origin)  # metres, not degrees
        assert np.allclose(back, (e, n, u), atol=1e-3)
        assert abs(h - h_r) < 1e-3
        assert abs(lat - lat_r) < 1e-9 and abs((lon - lon_r + 180) % 360 - 180) < 1e-9
