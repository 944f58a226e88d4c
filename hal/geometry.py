"""Rigid transforms, one convention everywhere above the codecs.

A pose is a 4x4 float64 homogeneous matrix named ``T_a_b``: it maps points expressed in frame ``b`` into frame ``a``
(``p_a = T_a_b @ p_b``). So ``T_world_camera`` is the camera's pose in the world, and ``T_a_c = T_a_b @ T_b_c``.
Units are metres and radians. Camera frames follow OpenCV (x right, y down, z forward) unless a name says ``_gl``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hal.errors import ConfigError

Pose = NDArray[np.float64]

# OpenGL camera (x right, y up, z backward) -> OpenCV camera (x right, y down, z forward)
T_CV_GL: Pose = np.diag([1.0, -1.0, -1.0, 1.0])


def as_pose(T: ArrayLike, *, name: str = "pose", tol: float = 1e-6) -> Pose:
    """Validate ``T`` as a rigid 4x4 transform (finite, orthonormal rotation, last row 0 0 0 1) and return a float64 copy.

    Raises ConfigError naming ``name`` on NaN, wrong shape or a non-rigid matrix.
    """
    arr = np.array(T, dtype=np.float64)
    if arr.shape != (4, 4):
        raise ConfigError(name, f"expected a 4x4 homogeneous transform, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(name, "contains NaN or infinite values", hint="check the source of the pose (sensor, solver)")
    R = arr[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=tol * 100) or abs(np.linalg.det(R) - 1.0) > tol * 100:
        raise ConfigError(name, "rotation part is not orthonormal with det +1")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise ConfigError(name, f"last row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    return arr


def make_pose(rotation: ArrayLike | None = None, translation: ArrayLike | None = None) -> Pose:
    """Build a 4x4 pose from a 3x3 rotation and a 3-vector translation (metres)."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = np.asarray(rotation, dtype=np.float64)
    if translation is not None:
        T[:3, 3] = np.asarray(translation, dtype=np.float64)
    return T


def invert(T: ArrayLike) -> Pose:
    """Inverse of a rigid transform (no general matrix inverse: exact and cheap)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def transform_points(T: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
    """Apply a pose to an (N, 3) array of points."""
    T = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def rotate_vectors(T: ArrayLike, vectors: ArrayLike) -> NDArray[np.float64]:
    """Apply only the rotation of a pose to an (N, 3) array of directions."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(vectors, dtype=np.float64) @ T[:3, :3].T


def rot_x(angle_rad: float) -> NDArray[np.float64]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> NDArray[np.float64]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> NDArray[np.float64]:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    """URDF convention: fixed-axis X then Y then Z, i.e. R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> Pose:
    """T_world_camera of an OpenCV camera at ``eye`` looking at ``target`` (z forward, y down, x right)."""
    eye_v = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye_v
    z /= np.linalg.norm(z)
    up_v = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up_v)
    if np.linalg.norm(x) < 1e-9:  # looking along up: pick any perpendicular
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_pose(np.stack([x, y, z], axis=1), eye_v)


def quat_wxyz_to_matrix(q: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion (w, x, y, z), SAPIEN's order, to a rotation matrix."""
    w, x, y, z = (float(v) for v in np.asarray(q, dtype=np.float64))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat_wxyz(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix to a unit quaternion (w, x, y, z) with w >= 0."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = np.array(q)
    return out if out[0] >= 0 else -out


# --- rotations: angles, rotation vectors, interpolation (shared by the sim and UR arms and the UR emulator) --------------


def rotation_angle(R0: ArrayLike, R1: ArrayLike) -> float:
    """The angle (rad, in [0, pi]) of the rotation taking ``R0`` to ``R1``."""
    a, b = np.asarray(R0, dtype=np.float64), np.asarray(R1, dtype=np.float64)
    c = (float(np.trace(a.T @ b)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


def rotvec_to_matrix(rv: ArrayLike) -> NDArray[np.float64]:
    """Rodrigues: rotation vector (axis * angle, rad) to a 3x3 matrix."""
    v = np.asarray(rv, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(v))
    if theta < 1e-12:
        return np.eye(3)
    k = v / theta
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.asarray(np.eye(3) + math.sin(theta) * Kx + (1 - math.cos(theta)) * (Kx @ Kx), dtype=np.float64)


def matrix_to_rotvec(R: ArrayLike) -> NDArray[np.float64]:
    """Inverse of :func:`rotvec_to_matrix`, angle in [0, pi], stable near 0 and pi."""
    m = np.asarray(R, dtype=np.float64)
    cos_t = max(-1.0, min(1.0, (np.trace(m) - 1.0) / 2.0))
    theta = math.acos(cos_t)
    if theta < 1e-9:
        return np.zeros(3)
    if math.pi - theta < 1e-6:
        # near pi: the axis is the column of (R + I) with the largest norm
        B = (m + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(B)))
        axis = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
        return np.asarray(axis * theta, dtype=np.float64)
    w = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]) / (2.0 * math.sin(theta))
    return np.asarray(w * theta, dtype=np.float64)


def slerp_rotation(R0: ArrayLike, R1: ArrayLike, s: float) -> NDArray[np.float64]:
    """The rotation a share ``s`` in [0, 1] of the way from ``R0`` to ``R1`` (about the one axis between them)."""
    a = np.asarray(R0, dtype=np.float64)
    return np.asarray(a @ rotvec_to_matrix(matrix_to_rotvec(a.T @ np.asarray(R1, dtype=np.float64)) * s), dtype=np.float64)


def slerp_quat_wxyz(q0: ArrayLike, q1: ArrayLike, t: float) -> NDArray[np.float64]:
    """Spherical interpolation of unit quaternions (w, x, y, z), along the shorter arc; linear when they nearly agree."""
    a, b = np.asarray(q0, dtype=np.float64), np.asarray(q1, dtype=np.float64)
    d = float(np.dot(a, b))
    if d < 0.0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + t * (b - a)
        return np.asarray(q / np.linalg.norm(q))
    th = math.acos(min(1.0, d))
    return np.asarray((math.sin((1 - t) * th) * a + math.sin(t * th) * b) / math.sin(th))


def rotation_axis_between(R0: ArrayLike, R1: ArrayLike) -> NDArray[np.float64]:
    """The unit axis (in the frame both are expressed in) of the rotation ``R1 @ R0.T``; zeros when they agree."""
    R = np.asarray(R1, dtype=np.float64) @ np.asarray(R0, dtype=np.float64).T
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    n = float(np.linalg.norm(v))
    return np.zeros(3) if n < 1e-12 else v / n
