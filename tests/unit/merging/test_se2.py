from __future__ import annotations

import math

import numpy as np
import pytest

from merge_server.merging.se2 import Rigid2, rigid_from_matrix


@pytest.mark.parametrize("t", [Rigid2(1.0, -2.0, 0.3), Rigid2(-5.0, 0.5, -3.0), Rigid2()])
def test_inverse_and_compose(t: Rigid2) -> None:
    u = Rigid2(0.7, 0.2, 2.0)
    ident = t @ t.inverse()
    assert abs(ident.x) < 1e-12 and abs(ident.y) < 1e-12 and abs(ident.theta) < 1e-12
    pts = np.array([[1.0, 2.0], [-3.0, 0.5]])
    np.testing.assert_allclose((t @ u).apply(pts), t.apply(u.apply(pts)), atol=1e-12)
    np.testing.assert_allclose(rigid_from_matrix(t.matrix()).matrix(), t.matrix(), atol=1e-12)


def test_distance_wraps_the_rotation() -> None:
    a, b = Rigid2(0.0, 0.0, math.pi - 0.1), Rigid2(3.0, 4.0, -math.pi + 0.1)
    assert a.distance_to(b) == pytest.approx((5.0, 0.2))
    assert (a @ b).theta == pytest.approx(0.0, abs=1e-12)


def test_non_finite_rejected() -> None:
    with pytest.raises(ValueError, match="finite"):
        Rigid2(math.nan, 0.0, 0.0)
