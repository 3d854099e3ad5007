"""Simulated sensors of the twin (the LiDAR); they read MuJoCo state, perception reads only their output."""
