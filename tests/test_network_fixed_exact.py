"""Fixed (control) points come back exactly as given: the engine holds coordinates relative to
their centroid for conditioning, and x − c + c is not always x in floating point."""

from __future__ import annotations

import numpy as np

from engine.network import adjust_network


def _round_trip_changes(X: np.ndarray, rows: slice) -> bool:
    c = X.mean(axis=0)
    return bool(np.any(((X - c) + c != X)[rows]))


def test_fixed_points_are_returned_bit_for_bit():
    rng = np.random.default_rng(7)
    # control points near the frame origin, new points 100 m away: the centroid round
    # trip changes some control coordinates (checked, so the test cannot pass vacuously)
    fixed = np.array([[0.1, 0.3], [37.7, 0.7], [0.9, 51.3]])
    free = np.array([[100.0, 80.0], [90.0, 110.0]]) + rng.uniform(-5, 5, size=(2, 2))
    X = np.vstack([fixed, free])
    assert _round_trip_changes(X, slice(0, 3))
    names = ["A", "B", "C", "P", "Q"]
    obs = [{"type": "distance", "from": a, "to": b,
            "value": float(np.hypot(*(X[names.index(b)] - X[names.index(a)])) + 0.001),
            "std": 0.002}
           for a, b in [("A", "P"), ("B", "P"), ("C", "P"), ("A", "Q"), ("B", "Q"),
                        ("C", "Q"), ("P", "Q")]]
    spec = {"dimension": 2,
            "points": [{"name": n, "coordinates": X[i].tolist(), "fixed": i < 3}
                       for i, n in enumerate(names)],
            "observations": obs}
    r = adjust_network(spec)
    got = np.asarray(r.coordinates)
    assert got[:3].tolist() == fixed.tolist()                  # exact, not approximately
    assert np.all(np.asarray(r.covariance)[:3] == 0)
    # the free points moved (the distances carry +1 mm), so the exactness is not a no-op
    assert np.max(np.abs(got[3:] - free)) > 1e-4


def test_fixed_heights_are_returned_bit_for_bit():
    h = [0.1, 1234.567890123, 0.3, 77.7]
    assert _round_trip_changes(np.array(h)[:, None], slice(0, 3))
    spec = {"dimension": 1,
            "points": [{"name": f"H{i}", "coordinates": [v], "fixed": i != 3}
                       for i, v in enumerate(h)],
            "observations": [{"type": "height_difference", "from": f"H{i}", "to": "H3",
                              "value": 77.7 - h[i] + 0.01 * i, "std": 0.001}
                             for i in range(3)]}
    r = adjust_network(spec)
    got = np.asarray(r.coordinates)[:, 0]
    assert got[:3].tolist() == h[:3]
    # H3 is the weighted mean of the three fixed-height predictions (equal weights)
    expected = np.mean([h[i] + 77.7 - h[i] + 0.01 * i for i in range(3)])
    assert abs(got[3] - expected) < 1e-9


def test_fixed_point_in_a_network_with_a_datum_defect():
    """One fixed point and slope distances only in 3D: the three rotations about it are free
    (defect 3). The fixed point comes back as given, and the gauge holds three parameters of
    free points (one per freedom)."""
    X = np.array([[0.1, 0.7, 0.3], [100.3, 0.9, 5.1], [50.7, 80.1, -3.7], [-40.9, 60.3, 12.9],
                  [20.3, -70.1, 30.7]])
    names = ["F", "P1", "P2", "P3", "P4"]
    obs = [{"type": "slope_distance", "from": names[a], "to": names[b],
            "value": float(np.linalg.norm(X[b] - X[a])) + 0.001 * (a - b), "std": 0.002}
           for a in range(5) for b in range(a + 1, 5)]
    spec = {"dimension": 3,
            "points": [{"name": n, "coordinates": X[i].tolist(), "fixed": i == 0}
                       for i, n in enumerate(names)],
            "observations": obs}
    r = adjust_network(spec)
    assert np.asarray(r.coordinates)[0].tolist() == X[0].tolist()
    assert r.gauge is not None and r.gauge.defect == 3
    assert sorted(r.gauge.freedoms) == ["rotation about x", "rotation about y",
                                        "rotation about z"]
    held = r.gauge.held_parameters
    assert len(set(held)) == 3 and set(held) <= set(r.parameter_names)
    assert not any(h.startswith("F.") for h in held)
