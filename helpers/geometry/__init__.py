"""Two-view geometry the book teaches: cameras, projection, E and F, errors, 8-point, RANSAC,
7-point, decomposing E and the cheirality test, triangulation, homographies (DLT, plane-induced,
the planar degeneracy of F), calibrated rectification and a small bundle adjustment.

Everything is torch and batched over leading dimensions (``*``), in the style of
``kornia.geometry.epipolar``: docstrings give shapes, inputs are checked with messages that name
what was got, and each function cites the equation of Hartley & Zisserman, *Multiple View
Geometry*, 2nd ed. (H&Z) that it implements. A function given numpy arrays returns numpy arrays
(computed in float64); given tensors it returns tensors and is differentiable where it says so.

Conventions (CONTRIBUTING.md): pixels in the OpenCV convention (centre of the top-left pixel is
(0, 0)); cameras with OpenCV axes (x right, y down, z forward), extrinsics camera-from-world
``T = [R | t]`` with ``x_cam = R X + t``; ``F`` maps view-1 points to view-2 lines,
``x2^T F x1 = 0``. Points are ``(*, N, 2)`` pixels or ``(*, N, 3)`` homogeneous.

The package, in the order its modules import each other: ``_core`` (input checks, numpy in /
numpy out, Hartley normalisation), ``cameras``, ``epipolar`` (E, F and their errors),
``solvers`` (8-point, RANSAC, 7-point), ``reconstruction`` (E -> (R, t), triangulation,
cheirality), ``homography``, ``rectification``, ``bundle``, ``trifocal`` (three views). Chapters and modules import the
package: ``from helpers import geometry as G; G.eight_point(pts1, pts2)``.
"""

from helpers.geometry._core import to_numpy
from helpers.geometry.cameras import (
    intrinsics_from_focal, look_at, relative_pose, project, camera_angle_deg, rotation_angle_deg,
    projection_matrix,
)
from helpers.geometry.epipolar import (
    skew, essential_from_pose, fundamental_from_essential, fundamental_from_cameras,
    rank2_projection, algebraic_error, sampson_distance, symmetric_epipolar_distance,
    singular_value_ratio, epipolar_lines, epipoles, normalize_fundamental,
)
from helpers.geometry.solvers import eight_point, ransac_fundamental, seven_point, fundamental_nullity
from helpers.geometry.reconstruction import decompose_essential, triangulate_points, pose_from_essential
from helpers.geometry.homography import homography_dlt, homography_from_plane
from helpers.geometry.rectification import rectify_calibrated
from helpers.geometry.bundle import bundle_adjust
from helpers.geometry.trifocal import (
    TRIFOCAL_PAIRS, cameras_from_trifocal, dehomogenize, epipolar_compatibility, epipoles_from_trifocal,
    fundamental_from_projections, fundamentals_from_trifocal, normalize_trifocal, perpendicular_lines,
    point_line_line, point_point_point, transfer_error, transfer_point, transform_trifocal,
    trifocal_consistency, trifocal_from_cameras,
)

__all__ = [
    "to_numpy",
    "intrinsics_from_focal",
    "look_at",
    "relative_pose",
    "skew",
    "essential_from_pose",
    "fundamental_from_essential",
    "fundamental_from_cameras",
    "project",
    "rank2_projection",
    "algebraic_error",
    "sampson_distance",
    "symmetric_epipolar_distance",
    "singular_value_ratio",
    "eight_point",
    "ransac_fundamental",
    "camera_angle_deg",
    "rotation_angle_deg",
    "epipolar_lines",
    "epipoles",
    "normalize_fundamental",
    "projection_matrix",
    "decompose_essential",
    "triangulate_points",
    "pose_from_essential",
    "seven_point",
    "fundamental_nullity",
    "homography_dlt",
    "homography_from_plane",
    "rectify_calibrated",
    "bundle_adjust",
    "TRIFOCAL_PAIRS", "trifocal_from_cameras", "transform_trifocal", "normalize_trifocal",
    "perpendicular_lines", "transfer_point", "transfer_error", "dehomogenize", "point_line_line", "point_point_point",
    "epipoles_from_trifocal", "cameras_from_trifocal", "fundamental_from_projections",
    "fundamentals_from_trifocal", "trifocal_consistency", "epipolar_compatibility",
]
