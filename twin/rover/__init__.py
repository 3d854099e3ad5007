"""The rover: mecanum kinematics, wheel velocity controller and wheel-encoder odometry (no MuJoCo import)."""
