"""Poses: KITTI pose files, TUM pose lines, PoseWriter and LiDAR/camera frame changes.

Convention: a pose is a 4x4 float64 matrix T_world_sensor. A relative transform
T_a_b = inv(T_world_a) @ T_world_b maps points of frame b into frame a.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import IO

import numpy as np

from odom.errors import DatasetError
from registration.geometry import invert, nearest_rotation, orthonormalize, relative, rotation_angle_deg  # noqa: F401  (re-exported)


def cumulative_distance(poses: np.ndarray) -> np.ndarray:
    """(F,) cumulative distance along the positions of (F, 4, 4) poses, in metres."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """(3, 3) V(phi) with t = V(phi) u for the SE(3) exponential of the twist (phi, u)."""
    theta = float(np.linalg.norm(phi))
    W = np.array([[0.0, -phi[2], phi[1]], [phi[2], 0.0, -phi[0]], [-phi[1], phi[0], 0.0]])
    if theta < 1e-6:  # series to second order
        return np.eye(3) + 0.5 * W + W @ W / 6.0
    return np.eye(3) + (1.0 - np.cos(theta)) / theta**2 * W + (theta - np.sin(theta)) / theta**3 * W @ W


def se3_power(T: np.ndarray, a: float) -> np.ndarray:
    """T^a = Exp(a Log(T)) of a rigid (4, 4) transform: the same body twist held a times as long
    (a = 2: the motion repeated, T @ T; a = 0.5: its half). Rotations up to 180 degrees."""
    from scipy.spatial.transform import Rotation

    phi = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    u = np.linalg.solve(_so3_left_jacobian(phi), T[:3, 3])
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(a * phi).as_matrix()
    out[:3, 3] = _so3_left_jacobian(a * phi) @ (a * u)
    return out


def camera_to_lidar(poses_cam: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """KITTI camera-frame poses (F, 4, 4) to the LiDAR frame: inv(Tr) @ P @ Tr."""
    # A general inverse: KITTI's Tr rotation is orthonormal only to ~1e-7.
    return np.linalg.inv(Tr) @ poses_cam @ Tr


def lidar_to_camera(poses_lidar: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """LiDAR-frame poses back to the KITTI camera frame: Tr @ T @ inv(Tr)."""
    return Tr @ poses_lidar @ np.linalg.inv(Tr)


def read_kitti_poses(path: str | Path) -> np.ndarray:
    """Read a KITTI poses file (one 3x4 row-major matrix per line) into (F, 4, 4)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: poses file not found")
    rows = []
    with path.open() as fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                values = [float(v) for v in line.split()]
            except ValueError as exc:
                raise DatasetError(f"{path}:{lineno}: not a number ({exc})") from exc
            if len(values) != 12:
                raise DatasetError(f"{path}:{lineno}: expected 12 values, got {len(values)}")
            rows.append(values)
    if not rows:
        raise DatasetError(f"{path}: no poses in file")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = np.asarray(rows).reshape(-1, 3, 4)
    return poses


def write_frame_indices(path: str | Path, indices) -> None:
    """frames.txt: one source frame index per line, the frames a run's poses are of."""
    Path(path).write_text("".join(f"{int(i)}\n" for i in indices))


def read_frame_indices(path: str | Path, length: int | None = None) -> list[int]:
    """The indices of a frames.txt, checked to increase and, given `length`, to lie in 0:length."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read the frame list ({exc.strerror})") from exc
    out: list[int] = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            i = int(line)
        except ValueError:
            raise DatasetError(f"{path}:{n}: expected one frame index per line, got {line.strip()!r}") from None
        if i < 0 or (length is not None and i >= length) or (out and i <= out[-1]):
            raise DatasetError(f"{path}:{n}: frame {i} is negative, not increasing or beyond the {length} poses")
        out.append(i)
    if not out:
        raise DatasetError(f"{path}: no frame indices")
    return out


def format_kitti_pose(T: np.ndarray) -> str:
    return " ".join(f"{v:.9e}" for v in T[:3, :4].reshape(-1))


def write_kitti_poses(path: str | Path, poses: np.ndarray) -> None:
    with Path(path).open("w") as fh:
        for T in poses:
            fh.write(format_kitti_pose(T) + "\n")


def format_tum_pose(stamp: float, T: np.ndarray) -> str:
    """TUM line: 'stamp tx ty tz qx qy qz qw'."""
    q = rotation_to_quaternion_xyzw(T[:3, :3])
    t = T[:3, 3]
    return f"{stamp:.6f} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"


def rotation_to_quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(nearest_rotation(R)).as_quat()  # scipy rejects det <= 0


class PoseWriter:
    """Writes KITTI and TUM pose files one line per frame and flushes each line,
    so an interrupted run keeps every pose it produced."""

    def __init__(self, kitti_path: Path, tum_path: Path, Tr: np.ndarray | None) -> None:
        self._Tr = Tr
        self._paths = (Path(kitti_path), Path(tum_path))
        self._kitti: IO[str] = self._paths[0].open("w")
        self._tum: IO[str] = self._paths[1].open("w")

    def _lines(self, stamp: float, T_lidar: np.ndarray) -> tuple[str, str]:
        T_out = lidar_to_camera(T_lidar[None], self._Tr)[0] if self._Tr is not None else T_lidar
        return format_kitti_pose(T_out) + "\n", format_tum_pose(stamp, T_out) + "\n"

    def write(self, stamp: float, T_lidar: np.ndarray) -> None:
        kitti, tum = self._lines(stamp, T_lidar)
        self._kitti.write(kitti)
        self._tum.write(tum)
        self._kitti.flush()
        self._tum.flush()

    def rewrite(self, stamps: np.ndarray, poses_lidar: np.ndarray) -> None:
        """Replace the files' contents, e.g. with the optimised poses at the end of a run. Each file is
        written beside and renamed over the old one: an interruption leaves the old or the new poses."""
        lines = [self._lines(float(stamp), T) for stamp, T in zip(stamps, poses_lidar)]
        self._kitti.close()
        self._tum.close()
        for k, path in enumerate(self._paths):
            tmp = path.with_name(path.name + ".tmp")
            tmp.write_text("".join(line[k] for line in lines))
            os.replace(tmp, path)
        self._kitti, self._tum = (path.open("a") for path in self._paths)

    def close(self) -> None:
        self._kitti.close()
        self._tum.close()
