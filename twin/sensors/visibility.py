"""Ground-truth visibility of the pedestrians in a LiDAR's last scan, for the perception metrics only.

It reads the scene's MuJoCo state (geom ids, leg poses, the sensor site), so it lives with the sensors;
the fractions themselves are ``twin.perception.metrics.visible_fraction`` (body look) and
``visible_fraction_legs`` (legs look), which need no MuJoCo.
"""

from __future__ import annotations

import numpy as np

from twin.perception.metrics import visible_fraction, visible_fraction_legs


class PedestrianVisibility:
    """Each pedestrian's visible fraction in a LiDAR's last scan (ground truth, for the metrics only): of its body
    capsule (``visible_fraction``) or, in the "legs" look, of its two legs at the scan height
    (``visible_fraction_legs``).

    `model`, `data`: a compiled twin scene with `n` pedestrians of `pedestrians` (its
    ``twin.world.pedestrians.PedestrianConfig``, which says the look); `lidar`: the ``twin.sensors.lidar.Lidar``
    scanning it. Call it after each scan with the sensor's true pose and the pedestrians' true centres in the
    sensor frame. Used by the closed loop (``twin.loop.LidarEstimator``) and ``scripts/bench_perception.py``.
    It reads MuJoCo state, so it lives here and not in ``twin.perception``, which never imports the world.
    """

    def __init__(self, model, data, lidar, pedestrians, n: int):
        from twin.world.pedestrians import leg_geom_ids, pedestrian_name

        self.model, self.data, self.lidar, self.n = model, data, lidar, int(n)
        self.legs = pedestrians.look == "legs"
        self.radius = float(pedestrians.radius_m)
        self.leg_radius = float(pedestrians.leg_radius_m)
        self._site = model.site(lidar.config.site).id
        if self.legs:
            self.leg_geom = leg_geom_ids(model, self.n)
        else:
            self.ped_geom = np.array([model.geom(f"{pedestrian_name(i)}_geom").id for i in range(self.n)],
                                     dtype=np.int64)
        #: (N, 2, 2) the legs' centres at the scan height in the sensor frame, of the last call (legs look).
        self.leg_robot: np.ndarray | None = None

    def __call__(self, pose_world: np.ndarray, gt_robot: np.ndarray) -> np.ndarray:
        """(N,) visible fractions in the last scan; `pose_world` (3,) the sensor's true x, y, yaw, `gt_robot`
        (N, 2) the pedestrians' true centres in its frame."""
        lidar = self.lidar
        if not self.legs:
            return visible_fraction(lidar.true_geom, lidar.angle_increment, self.ped_geom, gt_robot, self.radius)
        from twin.geometry import robot_from_world
        from twin.world.pedestrians import leg_points_at_height

        data = self.data
        z = float(data.site_xpos[self._site][2])
        pts = leg_points_at_height(data.geom_xpos[self.leg_geom], data.geom_xmat[self.leg_geom], z)
        self.leg_robot = robot_from_world((pts - pose_world[:2]).reshape(-1, 2), pose_world[2]).reshape(pts.shape)
        return visible_fraction_legs(lidar.true_geom, lidar.angle_increment, self.leg_geom, self.leg_robot,
                                     self.leg_radius)
