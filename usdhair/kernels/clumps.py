"""Clumps: pick clump curves among the guides and split the scalp into clumps around them."""

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from .connectivity import edges_of


def farthest_point_sample(roots, count):
    """Spread `count` samples over the roots, deterministically.

    roots (G, 3) float, count int in [1, G] -> (count,) int64 distinct root indices.
    Starts at the root nearest the centroid, then repeatedly takes the root farthest
    (straight line) from every root taken so far; ties go to the lowest index.
    """
    roots = np.asarray(roots, dtype=np.float64)
    if not 1 <= count <= len(roots):
        raise ValueError(f"count {count} is not in [1, {len(roots)}]")
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = np.argmin(np.linalg.norm(roots - roots.mean(axis=0), axis=1))
    nearest = np.linalg.norm(roots - roots[chosen[0]], axis=1)
    nearest[chosen[0]] = -1.0  # never again, even when roots coincide
    for i in range(1, count):  # one pass over the roots per sample
        chosen[i] = np.argmax(nearest)
        np.minimum(nearest, np.linalg.norm(roots - roots[chosen[i]], axis=1), out=nearest)
        nearest[chosen[i]] = -1.0  # taken roots stay at -1: the minimum never raises them
    return chosen


def assign_to_nearest(roots, triangles, centers):
    """Give every guide the clump of its nearest center over the scalp.

    roots (G, 3) float, triangles (T, 3) int guide indices (the connectivity mesh),
    centers (C,) int distinct guide indices -> (G,) int64 clump index in [0, C)
    (center k is clump k). "Nearest" is the shortest path along the mesh edges
    (edge length = distance between the roots), so a clump never reaches across a
    parting; a guide no center can reach through the mesh (a patch without a
    center, a guide in no triangle) takes the nearest center in a straight line.
    Each clump is connected through the mesh, or through the straight-line fallback.
    """
    roots = np.asarray(roots, dtype=np.float64)
    centers = np.asarray(centers, dtype=np.int64)
    n = len(roots)
    if len(centers) == 0 or centers.min() < 0 or centers.max() >= n or len(np.unique(centers)) != len(centers):
        raise ValueError("centers must be distinct guide indices")
    clump_of = np.full(n, -1, dtype=np.int64)
    clump_of[centers] = np.arange(len(centers))
    ids = np.full(n, -1, dtype=np.int64)
    triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if len(triangles):
        e = edges_of(triangles)
        # Explicit weights > 0: coincident roots stay connected whatever csgraph does with zeros.
        length = np.maximum(np.linalg.norm(roots[e[:, 0]] - roots[e[:, 1]], axis=1), np.finfo(np.float64).tiny)
        graph = coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        _, _, sources = dijkstra(graph, directed=False, indices=centers, min_only=True, return_predecessors=True)
        reached = sources >= 0
        ids[reached] = clump_of[sources[reached]]
    lost = ids < 0
    if lost.any():
        _, nearest = cKDTree(roots[centers]).query(roots[lost])
        ids[lost] = nearest
    ids[centers] = np.arange(len(centers))  # a center is its own clump, even between coincident roots
    return ids
