"""Poses as users have them, as the 4×4 matrices crmap's bindings take (NumPy only, no SciPy).

    T_world_sensor = crmap.pose_from_quaternion([x, y, z], [qx, qy, qz, qw])               # order="xyzw"
    T_world_sensor = crmap.pose_from_quaternion([x, y, z], [qw, qx, qy, qz], order="wxyz")
    q = crmap.quaternion_from_pose(T_world_sensor)                                         # [qx, qy, qz, qw]
    T = crmap.pose_from_rpy([x, y, z], roll, pitch, yaw)                                   # R = Rz(yaw) Ry(pitch) Rx(roll)

A quaternion's component order is never guessed from its values: "xyzw" (the default; ROS, Eigen's
coeffs(), SciPy) or "wxyz" (TUM files list x y z w; Eigen's constructor and many papers take w first). Quaternions are
normalised, so one printed to a few decimals gives an exact rotation. Every pose argument of the
bindings also accepts a 4×4 whose rotation is orthonormal only to 1e-3 (max |RᵀR − I|; float32 matrices
and rounded quaternions are ~1e-4): it becomes the nearest rotation (Pose::from_matrix4).

Bad input raises crmap.ConfigError (a ValueError) naming the argument.
"""
import numpy as np

from ._crmap import ConfigError, _cpp_defaults

__all__ = ["pose_from_quaternion", "quaternion_from_pose", "pose_from_rpy"]

_ORDERS = ("xyzw", "wxyz")

# The largest max |RᵀR − I| quaternion_from_pose accepts, as the library's poses do
# (Pose::kMaxRotationDeviation in crmap/geometry.h, read from there).
_MAX_ROTATION_DEVIATION = _cpp_defaults()["Pose"]["kMaxRotationDeviation"]


def _vector(value, n, name):
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (n,):
        raise ConfigError(f"{name}: expected shape ({n},), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ConfigError(f"{name}: entries must be finite, got {v.tolist()}")
    return v


def _check_order(order):
    if order not in _ORDERS:
        raise ConfigError(f"order: expected 'xyzw' or 'wxyz', got {order!r}")


def _pose(translation, R):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = _vector(translation, 3, "translation")
    return T


def pose_from_quaternion(translation, quaternion, order="xyzw"):
    """The 4×4 pose [R t; 0 0 0 1] of a translation (3,) and a rotation quaternion (4,) whose
    component order is `order` ("xyzw" or "wxyz"). The quaternion is normalised first; a zero or
    non-finite one raises ConfigError. q and −q give the same rotation."""
    _check_order(order)
    q = _vector(quaternion, 4, "quaternion")
    x, y, z, w = q if order == "xyzw" else (q[1], q[2], q[3], q[0])
    scale = max(abs(x), abs(y), abs(z), abs(w))
    if not scale > 0.0:
        raise ConfigError(f"quaternion: must not be zero, got {q.tolist()}")
    with np.errstate(over="ignore", under="ignore"):
        n = np.sqrt(w * w + x * x + y * y + z * z)
    if not (np.isfinite(n) and n > 1e-100):
        # Squares that overflow (components of 1e200) or vanish: scaled by the largest component first.
        x, y, z, w = x / scale, y / scale, z / scale, w / scale
        n = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    return _pose(translation, R)


def quaternion_from_pose(T, order="xyzw"):
    """The unit quaternion (4,) of a pose's rotation, in `order` ("xyzw" or "wxyz"), with w >= 0.
    T is a 4×4 or 3×4 pose, or a 3×3 rotation; a rotation within 1e-3 of orthonormal (max |RᵀR − I|)
    is first replaced by the nearest rotation (its polar factor U Vᵀ), others raise ConfigError."""
    _check_order(order)
    M = np.asarray(T, dtype=np.float64)
    if M.shape not in ((4, 4), (3, 4), (3, 3)):
        raise ConfigError(f"T: expected shape (4, 4), (3, 4) or (3, 3), got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ConfigError("T: entries must be finite")
    if M.shape == (4, 4) and not np.array_equal(M[3], [0.0, 0.0, 0.0, 1.0]):
        raise ConfigError(f"T: the last row of a 4×4 pose must be [0 0 0 1], got {M[3].tolist()}")
    R = M[:3, :3]
    deviation = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = float(np.linalg.det(R))
    if deviation > _MAX_ROTATION_DEVIATION or det <= 0.0:
        raise ConfigError(f"T: rotation is not orthonormal with det +1 (max |RᵀR − I| = {deviation:.6g}, det = {det:.6g})")
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    # Shepperd's method: divide by the largest of 4w², 4x², 4y², 4z² (from the trace and the diagonal).
    t = np.trace(R)
    if t >= max(R[0, 0], R[1, 1], R[2, 2]):
        w = 0.5 * np.sqrt(1.0 + t)
        x, y, z = (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        x = 0.5 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, y, z = (R[2, 1] - R[1, 2]) / (4 * x), (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x)
    elif R[1, 1] >= R[2, 2]:
        y = 0.5 * np.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        w, x, z = (R[0, 2] - R[2, 0]) / (4 * y), (R[0, 1] + R[1, 0]) / (4 * y), (R[1, 2] + R[2, 1]) / (4 * y)
    else:
        z = 0.5 * np.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        w, x, y = (R[1, 0] - R[0, 1]) / (4 * z), (R[0, 2] + R[2, 0]) / (4 * z), (R[1, 2] + R[2, 1]) / (4 * z)
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    if q[3] < 0.0:
        q = -q
    return q if order == "xyzw" else q[[3, 0, 1, 2]]


def pose_from_rpy(translation, roll, pitch, yaw):
    """The 4×4 pose of a translation (3,) and roll, pitch, yaw in radians about the fixed x, y and z
    axes, applied in that order: R = Rz(yaw) · Ry(pitch) · Rx(roll) (the aerospace / ROS convention)."""
    r, p, y = (float(v) for v in _vector([roll, pitch, yaw], 3, "roll, pitch, yaw"))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return _pose(translation, Rz @ Ry @ Rx)
