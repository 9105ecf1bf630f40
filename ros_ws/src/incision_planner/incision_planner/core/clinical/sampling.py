"""Surfaces sampled to a stated spacing, with the sampling error measured."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from .surfaces import Surface

__all__ = ["Sampled", "sample_surface"]

#: Random surface points the sampling error is measured with (a fixed seed: the report is reproducible).
_PROBES = 20000
#: The thinning cube's edge as a fraction of the spacing: 1/sqrt(2) keeps the measured error below the spacing
#: (one sample per cube of edge = spacing leaves gaps up to ~1.05 spacing on a sphere).
_CELL = 1 / np.sqrt(2)


@dataclass(frozen=True)
class Sampled:
    """Points (N, 3) on a surface, frame and unit of the surface.

    spacing : the requested spacing (the thinning's cube is spacing / sqrt(2)); 0 for a point set.
    error : the sampling error: the largest distance from a point of the surface to the nearest sample (measured at
        random surface points; for a point set, the largest nearest-neighbour distance halved).
    """

    points: NDArray[np.float64]
    spacing: float
    error: float


def sample_surface(surface: Surface, spacing: float, seed: int = 0) -> Sampled:
    """Points on ``surface`` no farther apart than ``spacing`` (the surface's unit).

    A mesh is subdivided until every edge is at most ``spacing`` (trimesh), then its vertices are thinned to one per
    cube of edge ``spacing / sqrt(2)`` (the vertex nearest the cube's centre): neighbouring samples are less than
    ``spacing`` apart, and the measured error stays below ``spacing`` (it is measured and reported, not
    assumed). A point set is taken as it is.
    """
    import trimesh

    if surface.faces is None:
        points = np.unique(surface.vertices, axis=0)
        distances, _ = cKDTree(points).query(points, k=2)
        return Sampled(points=points, spacing=0.0, error=float(np.max(distances[:, 1])) / 2)
    vertices, faces = trimesh.remesh.subdivide_to_size(surface.vertices, surface.faces, max_edge=spacing,
                                                       max_iter=20)
    scaled = np.asarray(vertices, dtype=float) / (spacing * _CELL)
    _, cell, counts = np.unique(np.floor(scaled).astype(np.int64), axis=0, return_inverse=True, return_counts=True)
    cell = cell.ravel()
    # per cell, the vertex nearest the cell's centre: the kept samples are then spread about ``spacing`` apart
    off_centre = np.linalg.norm(scaled - np.floor(scaled) - 0.5, axis=1)
    order = np.lexsort((off_centre, cell))
    keep = order[np.concatenate([[0], np.cumsum(counts)[:-1]])]
    points = np.asarray(vertices[np.sort(keep)], dtype=float)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    probes, _ = trimesh.sample.sample_surface(mesh, _PROBES, seed=seed)
    distances, _ = cKDTree(points).query(probes)
    return Sampled(points=points, spacing=spacing, error=float(distances.max()))
