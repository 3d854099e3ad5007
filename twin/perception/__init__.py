"""Perception: LiDAR scan -> person detections -> tracks -> NavState. Never imports mujoco or twin.world."""
