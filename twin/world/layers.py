"""Scene-wide MuJoCo facts: collision bits, geom groups, the LiDAR's ray mask and the arena's look.

Every MJCF writer (the rover generator, the composed twin scene, the shipped stand-alone scenes,
the pedestrians) takes its contact bits and geom groups from here, and the LiDAR takes its ray
mask from here, so that "the rover never sees itself" is one fact in one place.

Collision bits (contype / conaffinity): a pair collides when
``(contype_a & conaffinity_b) or (contype_b & conaffinity_a)``. Roller spheres and fast-wheel
capsules have no bits at all: they touch the floor only through explicit ``<pair>`` contacts
(``rover_model.wheel_floor_pairs``), which keeps the 40-odd roller bodies out of the broadphase
and the rollers of one wheel from colliding with each other.

Geom groups: MuJoCo's ray functions take a 6-entry include mask over geom groups. Every rover
geom (chassis, mast, LiDAR housing, hubs, every roller and wheel capsule, visual or collision)
lives in one of the two rover groups, so ``LIDAR_GEOMGROUP`` excludes the whole rover.
``mj_multiRay``'s ``bodyexclude`` is not enough: it drops one body, and the wheels and rollers are
bodies of their own.
"""

from __future__ import annotations

import numpy as np

# -- collision bits ---------------------------------------------------------------------------------------
BIT_WORLD = 1  # the floor
BIT_CHASSIS = 4  # rover bumper box and mast: pedestrians, walls (and the floor if it tips over)
BIT_PEDESTRIAN = 8  # pedestrians: the rover, walls, optionally each other; never the floor
BIT_WALL = 16
FLOOR_CONTYPE = BIT_WORLD
FLOOR_CONAFFINITY = BIT_CHASSIS
CHASSIS_CONTYPE = BIT_CHASSIS
CHASSIS_CONAFFINITY = BIT_PEDESTRIAN | BIT_WALL
WALL_CONTYPE = BIT_WALL
WALL_CONAFFINITY = BIT_CHASSIS | BIT_PEDESTRIAN

# -- geom groups ------------------------------------------------------------------------------------------
GROUP_WORLD = 0  # floor, walls
GROUP_PEDESTRIAN = 1
GROUP_ROVER_VISUAL = 2
GROUP_ROVER_COLLISION = 3
ROVER_GROUPS = (GROUP_ROVER_VISUAL, GROUP_ROVER_COLLISION)
#: Geoms that collide but that the LiDAR must not see: the pedestrians' body capsules in the "legs" look
#: (``PedestrianConfig.look``), where two leg geoms stand in for them at the scan height.
GROUP_LIDAR_HIDDEN = 4


def ray_geomgroup(exclude: tuple[int, ...] = ROVER_GROUPS) -> np.ndarray:
    """The (6,) uint8 include mask of MuJoCo's ray functions: every geom group but `exclude`."""
    mask = np.ones(6, dtype=np.uint8)
    mask[list(exclude)] = 0
    return mask


#: What the LiDAR sees: floor, walls, pedestrians (body capsules or legs); never the rover, nor what sits
#: in GROUP_LIDAR_HIDDEN (no geom does in the default "body" look, so there it is ray_geomgroup()'s mask).
LIDAR_GEOMGROUP = ray_geomgroup(ROVER_GROUPS + (GROUP_LIDAR_HIDDEN,))
LIDAR_GEOMGROUP.flags.writeable = False
