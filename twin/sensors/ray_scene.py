"""The ray-visible part of a scene as its own small MjModel, so that ``mj_multiRay`` skips the rover.

``mj_multiRay`` tests every ray against every geom of the model, and most of the twin's geoms are
the rover's own (47 rollers, hubs, chassis: 89 of 110 at 20 pedestrians) which the LiDAR's group
mask rejects one by one, for each of the 1081 beams. A ``RayScene`` holds a copy of only the geoms
a ray can hit (those ``mj_multiRay`` itself would keep for the same group mask: visible, in an
included group) with the same type, size and bounding boxes; before each scan it copies their
world poses (``geom_xpos``, ``geom_xmat``) out of the physics data and casts there. Ranges and hit
geoms are identical to casting in the full model (``tests/sensors/test_ray_scene.py`` checks it bit
for bit on moving scenes).

Inside the ray scene each ray is still tested against every geom (about 6 ns a pair), so
:meth:`RayScene.cast` also culls per chunk of beams: a geom whose horizontal footprint lies outside
the chunk's azimuth sector cannot be hit by any of its beams (a hit point lies in the geom, so its
projection on the ground plane lies in the geom's projection and on the ray's projection, which
leaves the sensor at the beam's azimuth), and it is moved to an excluded geom group for that chunk's
``mj_multiRay`` call (about 0.5 ns a pair). The footprint is bounded by a disk about the projected
centre whose radius comes from the geom's shape and current orientation (:func:`_footprint_radius`:
a standing capsule's is its own radius, 0.3 m for a pedestrian, where its bounding sphere
``geom_rbound`` is 0.85 m); never more than ``geom_rbound``. A plane (unbounded) is culled only
when no beam of the chunk meets it within range (a level sensor above the floor); geoms whose
disk contains the sensor and chunks whose beams are far from horizontal (the sensor tilted by more
than 25 degrees) are never culled. The chunks are narrower than the LiDAR's skew chunks (each
cast from its skew chunk's origin, so the hits are unchanged): about 135 beams (34 degrees,
``twin.sensors.lidar.CULL_CHUNK_BEAMS``), where the cost per scan levelled off; a chunk with nothing
left to hit is not cast at all. On 20-pedestrian scenes this casts 1.2-1.6x faster than bounding
spheres in the skew chunks did (interleaved on one core; the rover inside the crowd gains most),
and the ray scene itself about halves the cost against the full model.

Geoms that need assets (mesh, height field, SDF) cannot be copied this way; a scene with such a
ray-visible geom is cast in the full model (``RayScene.build`` returns None).
"""

from __future__ import annotations

import math
import weakref

import mujoco
import numpy as np
from numba import njit

_PRIMITIVES = {
    int(mujoco.mjtGeom.mjGEOM_PLANE): "plane",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
}
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: Group of the geoms a chunk's rays test; culled geoms go to group 5, which the mask excludes.
_CAST_GROUP, _CULLED_GROUP = 0, 5
_CAST_MASK = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
#: Angular margin (rad) added to every geom's half-width in the sector test.
_MARGIN_RAD = 1e-6


def ray_visible_geoms(model: mujoco.MjModel, geomgroup: np.ndarray) -> np.ndarray:
    """Ids of the geoms a ray with include mask `geomgroup` can hit (mj_ray's own elimination rules)."""
    group = np.minimum(np.maximum(model.geom_group, 0), 5)
    alpha = np.where(model.geom_matid >= 0, model.mat_rgba[np.maximum(model.geom_matid, 0), 3]
                     if model.nmat else 0.0, model.geom_rgba[:, 3])
    keep = (np.asarray(geomgroup)[group] != 0) & (alpha != 0)
    return np.flatnonzero(keep).astype(np.int64)


class RayScene:
    """A ray-only copy of a model's ray-visible geoms (see the module docstring)."""

    def __init__(self, source: mujoco.MjModel, geom_ids: np.ndarray):
        parts = []
        for i in geom_ids:
            size = " ".join(repr(float(x)) for x in source.geom_size[i])
            parts.append(f'<geom type="{_PRIMITIVES[int(source.geom_type[i])]}" size="{size}" '
                         'contype="0" conaffinity="0"/>')
        self.model = mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody>" + "".join(parts) + "</worldbody></mujoco>")
        if not (np.array_equal(self.model.geom_size, source.geom_size[geom_ids])
                and np.array_equal(self.model.geom_aabb, source.geom_aabb[geom_ids])):
            raise RuntimeError("RayScene: the copied geoms' sizes or bounding boxes differ from the source model's")
        self.data = mujoco.MjData(self.model)
        self._group = self.model.geom_group  # a view, kept: the bindings build a new one per attribute access
        #: Source-model geom id of each geom of the ray scene.
        self.source_geom = np.asarray(geom_ids, dtype=np.int64)
        #: source_ids as one lookup: entry 0 is "no hit" (-1), entry i + 1 is ray-scene geom i.
        self.source_lut = np.concatenate([[-1], self.source_geom]).astype(np.int32)

    @classmethod
    def build(cls, source: mujoco.MjModel, geomgroup: np.ndarray) -> RayScene | None:
        """The ray scene of `source` for `geomgroup` (cached per model), or None when a geom cannot be copied."""
        key = bytes(np.asarray(geomgroup, dtype=np.uint8))
        per_model = _CACHE.setdefault(source, {})
        if key not in per_model:
            ids = ray_visible_geoms(source, geomgroup)
            copyable = all(int(source.geom_type[i]) in _PRIMITIVES for i in ids)
            per_model[key] = cls(source, ids) if copyable else None
        return per_model[key]

    def sync(self, data: mujoco.MjData) -> None:
        """Copy the ray-visible geoms' world poses from the source model's `data`."""
        self.data.geom_xpos[:] = data.geom_xpos[self.source_geom]
        self.data.geom_xmat[:] = data.geom_xmat[self.source_geom]

    def cast(self, pnts: np.ndarray, vec: np.ndarray, bounds: np.ndarray, geom: np.ndarray, dist: np.ndarray,
             cutoff: float) -> None:
        """Cast the (n, 3) beam directions `vec` in chunks: chunk k covers beams ``bounds[k]:bounds[k + 1]``,
        cast from ``pnts[k]``, each against only the geoms that can lie in its sector (module docstring).
        `geom` gets ray-scene ids (see :meth:`source_ids`), `dist` the distances (-1: no hit)."""
        groups, any_cast = _sector_groups(self.data.geom_xpos, self.data.geom_xmat, self.model.geom_type,
                                          self.model.geom_size, self.model.geom_rbound, pnts, vec, bounds, cutoff)
        flat = vec.reshape(-1)
        for k in range(len(bounds) - 1):
            i0, i1 = int(bounds[k]), int(bounds[k + 1])
            if not any_cast[k]:  # nothing can be hit: mj_multiRay's own answer for a miss
                geom[i0:i1] = -1
                dist[i0:i1] = -1.0
                continue
            self._group[:] = groups[k]
            mujoco.mj_multiRay(self.model, self.data, pnts[k], flat[3 * i0:3 * i1], _CAST_MASK, 1, -1,
                               geom[i0:i1], dist[i0:i1], None, i1 - i0, cutoff)

    def source_ids(self, geom: np.ndarray) -> np.ndarray:
        """Source-model geom ids of ray-scene ids `geom` (-1 stays -1)."""
        return self.source_lut[geom + 1]


_PLANE, _SPHERE, _CAPSULE, _ELLIPSOID, _CYLINDER, _BOX = (
    int(t) for t in (mujoco.mjtGeom.mjGEOM_PLANE, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE,
                     mujoco.mjtGeom.mjGEOM_ELLIPSOID, mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX))


@njit(cache=True)
def _footprint_radius(gtype, size, xmat, rbound):
    """Radius of a disk about the geom's projected centre that holds its projection on the ground plane.

    `xmat`: the geom's world rotation, row-major (column i is local axis i). A sphere: its radius; a
    capsule or cylinder of radius r and half-length h along axis a: r + h |a_xy| (the cross-section
    projects inside radius r, the axis segment to h |a_xy| each way); a box or an ellipsoid (inside its
    box) with half-sizes s_i: sum_i s_i |column i_xy|. Never more than the bounding sphere `rbound`.
    """
    if gtype == _SPHERE:
        r = size[0]
    elif gtype == _CAPSULE or gtype == _CYLINDER:
        r = size[0] + size[1] * math.sqrt(xmat[2] * xmat[2] + xmat[5] * xmat[5])
    elif gtype == _BOX or gtype == _ELLIPSOID:
        r = 0.0
        for i in range(3):
            r += size[i] * math.sqrt(xmat[i] * xmat[i] + xmat[3 + i] * xmat[3 + i])
    else:
        r = rbound
    return min(r * (1.0 + 1e-9) + 1e-9, rbound)  # a hair of margin for rounding


@njit(cache=True)
def _plane_reachable(xpos, xmat, pnt, vec, i0, i1, cutoff):
    """Whether a beam i0 <= i < i1 cast from `pnt` can meet the plane (through `xpos`, normal = local z of
    `xmat`) within `cutoff`: a ray from the plane's front side meets it at h / (-v . n), so never when
    every beam points away or along it, or meets it beyond `cutoff` (a level sensor above the floor)."""
    nx, ny, nz = xmat[2], xmat[5], xmat[8]
    h = (pnt[0] - xpos[0]) * nx + (pnt[1] - xpos[1]) * ny + (pnt[2] - xpos[2]) * nz
    if h <= 0.0:
        return True  # behind or on the plane: leave it to mj_multiRay
    down = 0.0
    for i in range(i0, i1):
        down = max(down, -(vec[i, 0] * nx + vec[i, 1] * ny + vec[i, 2] * nz))
    return down * cutoff >= h * (1.0 - 1e-9)


@njit(cache=True)
def _sector_groups(xpos, xmat, gtype, size, rbound, pnts, vec, bounds, cutoff):
    """(chunks, ngeom) geom groups: _CAST_GROUP where a geom may be hit by a beam of the chunk, else culled;
    and (chunks,) whether any geom is cast in the chunk."""
    k, g = len(bounds) - 1, xpos.shape[0]
    out = np.full((k, g), _CULLED_GROUP, np.int32)
    any_cast = np.zeros(k, np.bool_)
    radius = np.empty(g)
    for j in range(g):
        radius[j] = _footprint_radius(gtype[j], size[j], xmat[j], rbound[j]) if rbound[j] > 0.0 else 0.0
    two_pi = 2.0 * math.pi
    for c in range(k):
        i0, i1 = bounds[c], bounds[c + 1] - 1
        im = (i0 + i1) // 2
        flat = True
        for i in (i0, im, i1):
            if vec[i, 0] * vec[i, 0] + vec[i, 1] * vec[i, 1] < 0.82:  # |v_xy| < 0.906: tilted over 25 degrees
                flat = False
        if not flat:
            out[c, :] = _CAST_GROUP
            any_cast[c] = g > 0
            continue
        a0 = math.atan2(vec[i0, 1], vec[i0, 0])
        a1 = math.atan2(vec[i1, 1], vec[i1, 0])
        am = math.atan2(vec[im, 1], vec[im, 0])
        width = (a1 - a0) % two_pi
        if (am - a0) % two_pi > width:  # the beams turn clockwise in the world: the sector runs from a1 to a0
            a0, width = a1, (a0 - a1) % two_pi
        for j in range(g):
            if gtype[j] == _PLANE:
                if _plane_reachable(xpos[j], xmat[j], pnts[c], vec, i0, i1 + 1, cutoff):
                    out[c, j] = _CAST_GROUP
                    any_cast[c] = True
                continue
            r = radius[j]
            dx, dy = xpos[j, 0] - pnts[c, 0], xpos[j, 1] - pnts[c, 1]
            d = math.sqrt(dx * dx + dy * dy)
            if r <= 0.0 or d <= r:  # planes (unbounded) and geoms whose footprint holds the sensor
                out[c, j] = _CAST_GROUP
                any_cast[c] = True
                continue
            half = math.asin(r / d) + _MARGIN_RAD
            rel = (math.atan2(dy, dx) - a0) % two_pi  # the centre's azimuth from the sector's start, [0, 2 pi)
            if rel <= width + half or rel >= two_pi - half:
                out[c, j] = _CAST_GROUP
                any_cast[c] = True
    return out, any_cast
