"""Planar geometry for swarm configurations: pure numpy/scipy functions.

Frames and units: every configuration is an array of horizontal positions,
shape ``(n, 2)``, columns ``(north, east)`` in metres (NED).  Angles are in
radians counter-clockwise *in the (north, east) plane* unless a name says
``_deg``; note that a positive angle in this plane turns north towards east,
i.e. it is clockwise seen from above, like a compass heading.

* :func:`classical_mds` -- a configuration from a distance matrix (up to a
  rigid motion and reflection), deterministic sign;
* :func:`rigid_align` -- the rotation (and optionally reflection) and
  translation that best map one configuration onto another (Kabsch);
* :func:`multilaterate` -- place one point from ranges to known anchors
  (GPS-style non-linear least squares, with covariance);
* :func:`rotation_matrix`, :func:`reflect`, :func:`horizontal_range`,
  :func:`configuration_distance` -- small helpers.
"""

from shoal.geometry._mds import classical_mds, complete_distances
from shoal.geometry._multilat import Multilateration, multilaterate, trilaterate_linear
from shoal.geometry._planar import (
    configuration_distance,
    horizontal_range,
    reflect,
    rotation_matrix,
)
from shoal.geometry._procrustes import RigidTransform, rigid_align

__all__ = [
    "Multilateration",
    "RigidTransform",
    "classical_mds",
    "complete_distances",
    "configuration_distance",
    "horizontal_range",
    "multilaterate",
    "reflect",
    "rigid_align",
    "rotation_matrix",
    "trilaterate_linear",
]
