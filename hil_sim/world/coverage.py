"""Coverage of a map: cells the footprint visited, cells the depth camera saw."""

from __future__ import annotations

import numpy as np

from hil_sim.world.config import CameraConfig
from hil_sim.world.grid import GridMap, footprint_cells
from hil_sim.world.sensors import camera_pose, pixel_rays


class CoverageTracker:
    """Visited and seen masks over the map's 0.25 m cells; shares are of the reachable cells."""

    def __init__(self, grid: GridMap, robot_radius: float) -> None:
        self.grid = grid
        self.radius = robot_radius
        self.visited = np.zeros(grid.occupancy.shape, dtype=bool)
        self.seen = np.zeros(grid.occupancy.shape, dtype=bool)
        self._reachable_count = max(int(grid.reachable.sum()), 1)

    def visit(self, x: float, y: float) -> int:
        """Mark the footprint's cells visited; how many were not before."""
        rows, cols = footprint_cells(self.grid, x, y, self.radius)
        new = int(np.count_nonzero(~self.visited[rows, cols]))
        self.visited[rows, cols] = True
        return new

    def see(self, depth: np.ndarray, pose: tuple[float, float, float], camera: CameraConfig,
            band_rows: tuple[float, float] = (40 / 60, 1.0)) -> None:
        """Mark the cells along each column's ray up to its nearest valid return in the band."""
        height, width = depth.shape
        r0, r1 = int(band_rows[0] * height), int(band_rows[1] * height)
        band = depth[r0:r1]
        valid = np.isfinite(band) & (band > 0)
        if not valid.any():
            return
        masked = np.where(valid, band, np.inf)
        row = masked.argmin(axis=0)
        z = masked[row, np.arange(width)]
        cols = np.flatnonzero(np.isfinite(z))
        xs, ys = pixel_rays(camera, width, height)
        cam = camera_pose(*pose, camera)
        direction = (cam.axis[None, :] + xs[cols, None] * cam.right[None, :]
                     + ys[r0 + row[cols], None] * cam.up[None, :])
        hit = cam.position[None, :2] + z[cols, None] * direction[:, :2]
        # Sample each ray every half cell from the camera to the hit.
        steps = np.linspace(0.0, 1.0, int(camera.max_range / (self.grid.resolution / 2)) + 1)
        points = cam.position[None, None, :2] + steps[None, :, None] * (hit - cam.position[:2])[:, None, :]
        res = self.grid.resolution
        j = np.floor(points[..., 0] / res).astype(int).ravel()
        i = np.floor(points[..., 1] / res).astype(int).ravel()
        inside = (i >= 0) & (i < self.grid.rows) & (j >= 0) & (j < self.grid.cols)
        self.seen[i[inside], j[inside]] = True

    @property
    def coverage(self) -> float:
        """Share of reachable free cells the footprint has touched."""
        return float((self.visited & self.grid.reachable).sum()) / self._reachable_count

    @property
    def seen_fraction(self) -> float:
        return float((self.seen & self.grid.reachable).sum()) / self._reachable_count
