"""Small geometric helpers on Gaussian sets shared by the extraction modules."""

from __future__ import annotations

import numpy as np

# Quaternions are normalised on use; this guards an all-zero (untrained) row.
_MIN_QUAT_NORM = 1e-12


def quat_to_rotmat(quats: np.ndarray) -> np.ndarray:
    """float64 [N, 3, 3] rotation matrices of quaternions [N, 4] (w, x, y, z), normalised here."""
    q = np.asarray(quats, dtype=np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), _MIN_QUAT_NORM)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    rot = np.empty((q.shape[0], 3, 3))
    rot[:, 0, 0] = 1 - 2 * (y * y + z * z)
    rot[:, 0, 1] = 2 * (x * y - w * z)
    rot[:, 0, 2] = 2 * (x * z + w * y)
    rot[:, 1, 0] = 2 * (x * y + w * z)
    rot[:, 1, 1] = 1 - 2 * (x * x + z * z)
    rot[:, 1, 2] = 2 * (y * z - w * x)
    rot[:, 2, 0] = 2 * (x * z - w * y)
    rot[:, 2, 1] = 2 * (y * z + w * x)
    rot[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return rot


def check_scan(points: np.ndarray, pose: np.ndarray) -> None:
    """Raise ValueError unless points is [N, >=3] and pose a finite [4, 4] transform."""
    if np.ndim(points) != 2 or np.shape(points)[1] < 3:
        raise ValueError(f"points must be [N, >=3], got shape {np.shape(points)}")
    if np.shape(pose) != (4, 4) or not np.all(np.isfinite(pose)):
        raise ValueError(f"pose must be a finite [4, 4] LiDAR-to-world matrix: {np.shape(pose)}")


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """float64 [N, 3]: points [N, >=3] (first three columns used) mapped by transform [4, 4]."""
    transform = np.asarray(transform, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    return pts @ transform[:3, :3].T + transform[:3, 3]


def inverse_covariances(rotations: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """float64 [N, 3, 3] Σ⁻¹ = R diag(1/s²) Rᵀ of rotations [N, 3, 3] and std-devs [N, 3]."""
    inv_var = 1.0 / np.square(np.asarray(scales, dtype=np.float64))
    # Batched matmul: several times faster than the equivalent three-operand einsum.
    return (rotations * inv_var[:, None, :]) @ rotations.transpose(0, 2, 1)


def quadric_coefficients(inverse_covariance: np.ndarray) -> np.ndarray:
    """[N, 6] the coefficients of the quadric x'Σ⁻¹x of Σ⁻¹ [N, 3, 3] (dtype kept): a third of
    the memory traffic of gathering 3x3 matrices per (Gaussian, point) pair."""
    c = inverse_covariance
    return np.stack([c[:, 0, 0], c[:, 1, 1], c[:, 2, 2],
                     2 * c[:, 0, 1], 2 * c[:, 0, 2], 2 * c[:, 1, 2]], axis=1)


def quadric_form(q: np.ndarray, d: np.ndarray) -> np.ndarray:
    """x'Σ⁻¹x from the six quadric coefficients q [..., 6] and offsets d [..., 3] -> [...]."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    return (q[..., 0] * x * x + q[..., 1] * y * y + q[..., 2] * z * z
            + q[..., 3] * x * y + q[..., 4] * x * z + q[..., 5] * y * z)


def box_half_extents(rotations: np.ndarray, scales: np.ndarray, sigma: float) -> np.ndarray:
    """float64 [N, 3]: half extents of the axis-aligned box around each ellipsoid at `sigma`;
    rotations [N, 3, 3], scales [N, 3] (standard deviations).

    The ellipsoid {x : |x - μ|_Σ ≤ σ} spans ± σ √Σ_aa along axis a, with Σ = R diag(s²) Rᵀ.
    """
    var = np.square(np.asarray(scales, dtype=np.float64))
    diag = np.einsum("nij,nj->ni", np.square(rotations), var)
    return sigma * np.sqrt(diag)
