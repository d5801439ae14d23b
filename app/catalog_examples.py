"""The worked examples of the catalog's point models (``app.catalog.POINT_MODELS``): the
requests shown in the OpenAPI document for ``/v1/fit/<model>`` (their stored answers are in
``schemas/examples/``) and the planned points of ``/v1/design/<model>``."""

from __future__ import annotations

import numpy as np

# -- circle2d --------------------------------------------------------------------------------
# a 0.6 rad arc of the circle with centre (2, −1) and radius 5, σ = 0.01
CIRCLE2D_EXAMPLE = {
    "points": [[6.8923, -0.0199], [6.7742, 0.4818], [6.6167, 0.9482], [6.3824, 1.3893],
               [6.1342, 1.8396], [5.8269, 2.2088], [5.474, 2.6028]],
    "covariance": {"sigma": 0.01}}

# fourteen points (σ = 0.01, simulated) on 4.6 rad of the circle with centre (12, −3) and radius
# 4, and six gross outliers (points 0, 1, 5, 6, 12, 17) uniform in the box around it
CIRCLE2D_RANSAC_EXAMPLE = {
    "points": [[8.027, -6.3346], [15.5663, -1.4717], [8.4404, -1.2059], [12.3436, -6.9824],
               [15.4052, -0.9045], [16.722, -4.889], [14.8429, -6.3835], [14.4653, 0.147],
               [15.9132, -2.195], [11.8112, 0.9847], [10.9479, -6.8349], [9.2592, -0.0744],
               [11.0896, -0.8777], [10.4489, 0.6946], [8.6916, -5.2223], [8.0247, -2.5588],
               [9.6803, -6.2366], [14.9773, -2.764], [8.1134, -3.9565], [13.2236, 0.8233]],
    "covariance": {"sigma": 0.01},
    "options": {"ransac": {"seed": 42}}}


# -- ellipse2d -------------------------------------------------------------------------------
# edge points of an ellipse in an image (pixels, σ = 0.5 px) over 240° of its perimeter:
# centre (412, 305), semi-axes 86 and 51, major axis at 0.52 rad
ELLIPSE2D_EXAMPLE = {
    "points": [[412.13, 249.41], [436.85, 259.32], [459.56, 275.2], [477.35, 295.32],
               [488.15, 315.22], [490.89, 333.32], [485.45, 350.16], [472.55, 360.51],
               [453.43, 365.83], [430.26, 365.36], [404.98, 357.97], [380.25, 345.61],
               [358.56, 328.8], [344.03, 309.15]],
    "covariance": {"sigma": 0.5}}


# -- line2d ----------------------------------------------------------------------------------
# an edge x ≈ 2 (a vertical line), σ = 0.01 per coordinate, the third point measured with a
# covariance elongated along the edge
LINE2D_EXAMPLE = {"points": [[2.0131, -4.0], [1.9934, -2.5], [2.0046, -1.0], [1.9898, 0.5],
                      [2.0102, 2.0], [1.9957, 3.5], [2.0013, 5.0]],
           "covariance": {"blocks": [[[1e-4, 0], [0, 1e-4]], [[1e-4, 0], [0, 1e-4]],
                                     [[1e-4, 0], [0, 4e-4]], [[1e-4, 0], [0, 1e-4]],
                                     [[1e-4, 0], [0, 1e-4]], [[1e-4, 0], [0, 1e-4]],
                                     [[1e-4, 0], [0, 1e-4]]]}}

# fourteen points (σ = 0.02, simulated) on y = 0.5 x + 1, 0 ≤ x ≤ 13, and six gross outliers
# (points 0, 6, 13, 14, 15, 19) uniform in the box around them
LINE2D_RANSAC_EXAMPLE = {
    "points": [[2.0124, 8.3174], [3.009, 2.4878], [4.9945, 3.4818], [1.034, 1.5077],
               [9.014, 5.4945], [9.9819, 5.9974], [2.5637, -0.7155], [6.0202, 4.0375],
               [12.9941, 7.4734], [4.0152, 3.0124], [1.9777, 2.0366], [0.0336, 1.0015],
               [11.9902, 7.017], [12.7596, 3.668], [2.7845, 6.6381], [0.2843, -1.2275],
               [6.9873, 4.5343], [10.9783, 6.4946], [7.9883, 5.0157], [0.4357, 7.9272]],
    "covariance": {"sigma": 0.02},
    "options": {"ransac": {"seed": 42}}}


# -- plane3d ---------------------------------------------------------------------------------
# a roof patch (normal tilted 30° from the vertical), total-station points with σ = 3 mm
PLANE3D_POINTS = [[12.0, 5.0009, 7.9992], [13.9973, 5.2584, 8.147], [16.0002, 4.8308, 7.8985],
          [17.9981, 5.0881, 8.0511], [12.5003, 7.1623, 9.2499], [14.5021, 7.4208, 9.3986],
          [16.4943, 6.9014, 9.0945], [18.1993, 7.2479, 9.3008], [13.0005, 6.1253, 8.6424],
          [16.9984, 6.2123, 8.7003]]
PLANE3D_EXAMPLE = {"points": PLANE3D_POINTS, "covariance": {"sigma": 0.003}}
# the same points from a laser scanner at the origin: 5 mm along the line of sight, 2 mm across
PLANE3D_SCANNER_BLOCKS = [
    [[1.698e-05, 5.409e-06, 8.652e-06], [5.409e-06, 6.254e-06, 3.605e-06],
     [8.652e-06, 3.605e-06, 9.767e-06]],
    [[1.819e-05, 5.331e-06, 8.259e-06], [5.331e-06, 6.003e-06, 3.103e-06],
     [8.259e-06, 3.103e-06, 8.807e-06]],
    [[1.973e-05, 4.75e-06, 7.766e-06], [4.75e-06, 5.434e-06, 2.345e-06],
     [7.766e-06, 2.345e-06, 7.834e-06]],
    [[2.041e-05, 4.638e-06, 7.339e-06], [4.638e-06, 5.311e-06, 2.075e-06],
     [7.339e-06, 2.075e-06, 7.283e-06]],
    [[1.519e-05, 6.414e-06, 8.284e-06], [6.414e-06, 7.675e-06, 4.746e-06],
     [8.284e-06, 4.746e-06, 1.013e-05]],
    [[1.649e-05, 6.389e-06, 8.092e-06], [6.389e-06, 7.269e-06, 4.141e-06],
     [8.092e-06, 4.141e-06, 9.244e-06]],
    [[1.82e-05, 5.941e-06, 7.828e-06], [5.941e-06, 6.486e-06, 3.275e-06],
     [7.828e-06, 3.275e-06, 8.316e-06]],
    [[1.879e-05, 5.891e-06, 7.559e-06], [5.891e-06, 6.346e-06, 3.01e-06],
     [7.559e-06, 3.01e-06, 7.863e-06]],
    [[1.662e-05, 5.946e-06, 8.39e-06], [5.946e-06, 6.802e-06, 3.953e-06],
     [8.39e-06, 3.953e-06, 9.577e-06]],
    [[1.905e-05, 5.499e-06, 7.702e-06], [5.499e-06, 6.01e-06, 2.815e-06],
     [7.702e-06, 2.815e-06, 7.942e-06]]]
PLANE3D_SCANNER_EXAMPLE = {"points": PLANE3D_POINTS,
                           "covariance": {"blocks": PLANE3D_SCANNER_BLOCKS}}


# -- sphere3d --------------------------------------------------------------------------------
# a reference sphere (r = 0.1 m, centre (1.25, −0.4, 0.9)) scanned from one side, σ = 0.5 mm
SPHERE3D_EXAMPLE = {"points": [[1.14923, -0.40024, 0.89951], [1.16184, -0.44741, 0.8996],
                      [1.16223, -0.39816, 0.85179], [1.16219, -0.35204, 0.89804],
                      [1.16163, -0.39937, 0.94862], [1.18707, -0.45415, 0.84387],
                      [1.18752, -0.34124, 0.84747], [1.18724, -0.3431, 0.95416],
                      [1.18774, -0.45517, 0.95523], [1.2141, -0.49248, 0.89966],
                      [1.21387, -0.36145, 0.81531], [1.21317, -0.3546, 0.98114]],
           "covariance": {"sigma": 0.0005}}


# -- cylinder3d ------------------------------------------------------------------------------
# a pipe (radius 0.15 m, axis through (10, 5, 2) at 0.3 rad from the x axis, rising 2 %)
# scanned from above: sixteen points over its upper half along 1.5 m, σ = 1 mm (simulated)
CYLINDER3D_EXAMPLE = {
    "points": [[9.2384, 4.9174, 2.0166], [9.2633, 4.8286, 2.1242], [9.3016, 4.7077, 2.1159],
               [9.3256, 4.637, 2.0223], [9.7169, 5.0676, 2.0174], [9.7415, 4.9778, 2.1333],
               [9.7751, 4.8743, 2.1354], [9.8056, 4.7834, 2.0152], [10.1953, 5.2122, 2.0422],
               [10.2165, 5.1385, 2.1376], [10.255, 5.0151, 2.1414], [10.2831, 4.9354, 2.0401],
               [10.6722, 5.3637, 2.0374], [10.6945, 5.2854, 2.1495], [10.7348, 5.1568, 2.1497],
               [10.7589, 5.0808, 2.042]],
    "covariance": {"sigma": 0.001}}

# -- design mode: planned points ----------------------------------------------------------------
def rounded(points, digits: int = 6) -> list[list[float]]:
    """Planned coordinates rounded to ``digits`` decimals (as a request states them)."""
    return np.round(np.asarray(points, dtype=float), digits).tolist()


_t = np.linspace(0.0, 2.0, 8)
_u, _w = np.meshgrid(np.linspace(0.3, 1.3, 3), np.linspace(0.0, 2.0, 4))
DESIGN_EXAMPLES: dict[str, tuple[str, dict]] = {
    "circle2d": ("Circle: eight planned points on a 2 rad arc",
                 {"points": rounded(np.c_[2 + 5 * np.cos(_t), -1 + 5 * np.sin(_t)]),
                  "covariance": {"sigma": 0.01}, "parameters_of_interest": ["r"]}),
    "line2d": ("Line: five planned points 1 m apart, planned φ and d",
               {"points": rounded(np.c_[np.arange(5.0), 0.5 * np.arange(5.0) + 1]),
                "covariance": {"sigma": 0.01},
                "start": {"phi": float(np.arctan2(1, -0.5)),
                               "d": float(1 / np.hypot(1, 0.5))}}),
    "ellipse2d": ("Ellipse: ten planned points over 270°",
                  {"points": rounded(np.c_[412 + 86 * np.cos(np.linspace(0, 4.7, 10)),
                                       305 + 51 * np.sin(np.linspace(0, 4.7, 10))]),
                   "covariance": {"sigma": 0.5}}),
    "sphere3d": ("Sphere: twelve planned points on one side",
                 {"points": rounded(np.c_[(np.cos(_u) * np.cos(_w)).ravel(),
                                      (np.cos(_u) * np.sin(_w)).ravel(),
                                      np.sin(_u).ravel()] * 0.1 + [1.25, -0.4, 0.9]),
                  "covariance": {"sigma": 0.0005}}),
    "plane3d": ("Plane: six planned points on a tilted roof patch",
                {"points": rounded([[x, y, 0.5 * y + 2] for x in (0.0, 4.0, 8.0)
                                for y in (0.0, 3.0)]),
                 "covariance": {"sigma": 0.003}}),
    "cylinder3d": ("Cylinder: twelve planned points on a third of a pipe along 2 m",
                   {"points": rounded([[z, 0.2 * np.cos(a), 0.2 * np.sin(a)]
                                   for z in (0.0, 1.0, 2.0) for a in (0.2, 0.9, 1.6, 2.3)]),
                    "covariance": {"sigma": 0.001}, "parameters_of_interest": ["r"]}),
}
