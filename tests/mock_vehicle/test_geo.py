"""The fast NED -> geodetic conversion agrees with pymap3d (WGS-84)."""

from __future__ import annotations

import numpy as np
import pymap3d
import pytest

from mock_vehicle.geo import NedToGeodetic


@pytest.mark.parametrize("origin", [(-35.363261, 149.16523, 584.0), (47.397742, 8.545594, 488.0), (0.0, 0.0, 0.0),
                                    (89.9, 10.0, 100.0), (-80.0, -170.0, 3000.0)])
def test_matches_pymap3d(origin):
    rng = np.random.default_rng(0)
    convert = NedToGeodetic(*origin)
    for n, e, d in zip(rng.uniform(-5e3, 5e3, 200), rng.uniform(-5e3, 5e3, 200), rng.uniform(-500, 50, 200)):
        lat, lon, alt = convert(n, e, d)
        ref = pymap3d.ned2geodetic(n, e, d, *origin)
        assert lat == pytest.approx(float(ref[0]), abs=1e-10)
        assert lon == pytest.approx(float(ref[1]), abs=1e-10)
        assert alt == pytest.approx(float(ref[2]), abs=1e-6)
