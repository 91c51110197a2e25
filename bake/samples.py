# SPDX-License-Identifier: GPL-3.0-or-later
"""Sample points: where the bake estimates transfer, and which stored element each estimate belongs to.

A :class:`Samples` holds, for one object, N sample points in world space:

- ``positions`` (N, 3) float64 and ``normals`` (N, 3) float64 (unit shading normals);
- ``element`` (N,) int64: the stored element the sample belongs to (a vertex of the original mesh for ``kind``
  'VERTEX'; a texel for light maps), sorted ascending, every valid element has at least one sample;
- ``weights`` (N,) float64: the sample's share of its element (they sum to 1 per element);
- ``rank`` (N,) int64: the sample's index among its element's samples (0, 1, ...), and ``counts`` (E,) int64 the
  number of samples of each element; an element's ray budget is split over its samples round-robin (ray j of the
  element's sequence goes to its sample ``j mod counts``), so the rays per element stay ``samples``.

``element_count`` is the number of stored elements (E); ``valid`` (E,) bool marks those that get a transfer.
"""

import numpy as np


class Samples:
    """Sample points of one object (see the module docstring)."""

    def __init__(self, kind, element_count, valid, positions, normals, element, weights):
        self.kind = kind
        self.element_count = int(element_count)
        self.valid = np.asarray(valid, dtype=bool)
        self.positions = np.asarray(positions, dtype=np.float64)
        self.normals = np.asarray(normals, dtype=np.float64)
        self.element = np.asarray(element, dtype=np.int64)
        self.weights = np.asarray(weights, dtype=np.float64)
        self.counts = np.bincount(self.element, minlength=self.element_count).astype(np.int64)
        first = np.concatenate([[0], np.cumsum(self.counts)[:-1]])
        self.rank = np.arange(len(self.element), dtype=np.int64) - first[self.element]

    def __len__(self):
        return len(self.element)


def vertex_samples(arr):
    """One sample per valid vertex of :class:`~.mesh.MeshArrays` ``arr``, at the vertex with its vertex normal."""
    idx = np.flatnonzero(arr.valid)
    return Samples('VERTEX', arr.vertex_count, arr.valid, arr.positions[idx], arr.normals[idx], idx,
                   np.ones(idx.size))
