"""The synthetic sensor: a Velodyne HDL-64E-like spinning LiDAR ray cast into the town's Scene,
from one pose or, for a sweep, from the pose at each azimuth column's time."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from odom.datasets.synthetic_mesh import Scene
from odom.trajectory import invert, se3_power

if TYPE_CHECKING:
    from odom.datasets.synthetic import SyntheticConfig


def beam_elevations_deg(config: SyntheticConfig) -> np.ndarray:
    """(beams,) elevation of each laser, top to bottom, evenly spaced over the vertical FOV."""
    return np.linspace(config.fov_up_deg, config.fov_down_deg, config.beams)


class LidarSimulator:
    """HDL-64E-like spinning LiDAR ray cast into a Scene."""

    def __init__(self, scene: Scene, config: SyntheticConfig) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.config = config
        self.albedo = scene.albedo
        # Cast in a frame centred on the scene so float32 keeps sub-millimetre precision.
        self.offset = scene.vertices.mean(0)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor((scene.vertices - self.offset).astype(np.float32)),
                                 o3d.core.Tensor(scene.triangles.astype(np.uint32)))
        elev = np.radians(beam_elevations_deg(config))
        self._cos_el, self._sin_el = np.cos(elev), np.sin(elev)

    def scan(self, T_town_lidar: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(N, 4) float32 x, y, z, reflectance in the LiDAR frame, every ray from one pose."""
        return self._cast(lambda az: T_town_lidar, rng)[0]

    def sweep(self, T_start: np.ndarray, T_end: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """One rotation while the sensor moves from T_start to T_end (constant twist): (N, 4) float32
        x, y, z, reflectance, each point in the sensor frame at its own time, and (N,) that time as a
        fraction of the sweep in [0, 1) (the azimuth over a full turn)."""
        delta = invert(T_start) @ T_end

        def poses(az: np.ndarray) -> np.ndarray:
            return np.stack([T_start @ se3_power(delta, a) for a in az / (2 * np.pi)])

        return self._cast(poses, rng)

    def _cast(self, poses: Callable[[np.ndarray], np.ndarray], rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Ray cast one turn, each azimuth column from poses(az): (A, 4, 4), or one (4, 4) for all;
        returns the points and each one's azimuth fraction of the turn."""
        cfg = self.config
        az = (np.arange(cfg.azimuth_steps) + rng.random()) * (2 * np.pi / cfg.azimuth_steps)  # (A,)
        dirs = np.stack([self._cos_el[:, None] * np.cos(az)[None], self._cos_el[:, None] * np.sin(az)[None],
                         np.broadcast_to(self._sin_el[:, None], (cfg.beams, cfg.azimuth_steps))], -1).reshape(-1, 3)
        T = poses(az)
        frac = np.tile(az / (2 * np.pi), cfg.beams)  # (B*A,) rays are ordered beam-major, column-minor
        rays = np.empty((len(dirs), 6), np.float32)
        if T.ndim == 2:  # one pose
            rays[:, :3] = T[:3, 3] - self.offset
            rays[:, 3:] = dirs @ T[:3, :3].T
        else:  # (A, 4, 4), one per column
            rays[:, :3] = np.tile(T[:, :3, 3], (cfg.beams, 1)) - self.offset
            rays[:, 3:] = np.einsum("nij,nj->ni", np.tile(T[:, :3, :3], (cfg.beams, 1, 1)), dirs)
        hit = self.scene.cast_rays(self._o3d.core.Tensor(rays), nthreads=cfg.threads)
        rng_m = hit["t_hit"].numpy().astype(np.float64)
        prim = hit["primitive_ids"].numpy()
        normals = hit["primitive_normals"].numpy()
        keep = np.isfinite(rng_m) & (rng_m <= cfg.max_range_m)
        keep &= rng.random(len(keep)) >= cfg.dropout
        rng_m, prim, normals, d_local, d_world = rng_m[keep], prim[keep], normals[keep], dirs[keep], rays[keep, 3:]
        noisy = rng_m + rng.normal(0.0, cfg.range_noise_m, len(rng_m))
        ok = (noisy > 0.5) & (noisy <= cfg.max_range_m)
        cos_inc = np.abs((normals * d_world).sum(1))
        refl = self.albedo[prim] * (0.25 + 0.75 * cos_inc) * np.exp(-rng_m / 400.0)
        refl = np.clip(refl + rng.normal(0.0, 0.01, len(refl)), 0.0, 1.0)
        out = np.empty((int(ok.sum()), 4), np.float32)
        out[:, :3] = d_local[ok] * noisy[ok, None]
        out[:, 3] = refl[ok]
        return out, frac[keep][ok]
