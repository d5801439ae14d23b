"""``minus`` is the inverse of ``plus`` on every parameter block (Ceres' Manifold::Minus):
minus(plus(x, δ), x) = δ, and plus(x, minus(y, x)) = y for y where the update reaches."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from engine.manifolds import Euclidean, ParameterSpace, Rotation3, UnitVector

RNG = np.random.default_rng(20261225)


def unit(n: int) -> np.ndarray:
    v = RNG.normal(size=n)
    return v / np.linalg.norm(v)


def rotation() -> np.ndarray:
    return Rotation.from_rotvec(RNG.normal(size=3)).as_matrix().ravel()


@pytest.mark.parametrize("block, point", [
    (Euclidean(4), lambda: RNG.normal(size=4)),
    (UnitVector(3), lambda: unit(3)),
    (UnitVector(4), lambda: unit(4)),
    (Rotation3(), rotation),
])
def test_minus_inverts_plus(block, point):
    for _ in range(20):
        x = point()
        d = RNG.normal(scale=0.5, size=block.tangent_size)   # |δ| < π for the rotations
        y = block.plus(x, d)
        assert block.minus(y, x) == pytest.approx(d, abs=1e-12)
        other = block.normalise(point()) if isinstance(block, Rotation3) else point()
        if isinstance(block, UnitVector) and other @ x <= 0:
            other = -other                                    # into the hemisphere of x
        assert block.plus(x, block.minus(other, x)) == pytest.approx(other, abs=1e-10)
    assert block.minus(x, x) == pytest.approx(np.zeros(block.tangent_size), abs=1e-15)


def test_unit_vector_minus_is_the_tangent_offset_of_the_gnomonic_chart():
    """Independently: x = e_z, J = an orthonormal basis of the xy-plane; y at polar angle θ
    and azimuth φ gives |δ| = tan θ (central projection onto the tangent plane)."""
    x = np.array([0.0, 0.0, 1.0])
    theta, phi = 0.7, 1.1
    y = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    d = UnitVector(3).minus(y, x)
    assert np.linalg.norm(d) == pytest.approx(np.tan(theta), rel=1e-13)


def test_unit_vector_outside_the_hemisphere_is_refused():
    x = unit(3)
    with pytest.raises(ValueError, match="hemisphere"):
        UnitVector(3).minus(-x, x)


def test_rotation_minus_is_the_angle_between_the_rotations():
    X = rotation()
    axis = unit(3)
    Y = (Rotation.from_rotvec(2.5 * axis).as_matrix() @ X.reshape(3, 3)).ravel()
    assert Rotation3().minus(Y, X) == pytest.approx(2.5 * axis, abs=1e-12)


def test_parameter_space_minus_block_by_block():
    space = ParameterSpace([Euclidean(2), UnitVector(3), Rotation3()])
    x = np.concatenate([RNG.normal(size=2), unit(3), rotation()])
    d = RNG.normal(scale=0.3, size=space.tangent_size)
    assert space.tangent_size == 2 + 2 + 3
    assert space.minus(space.plus(x, d), x) == pytest.approx(d, abs=1e-12)
