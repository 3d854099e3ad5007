<mujoco model="mecanum_rover_fast_scene">
  <include file="rover_fast.xml"/>

  <!-- Anisotropic friction is aligned with the contact frame only for capsule-plane contacts: the
       first tangent is the capsule axis (the free roller direction). cone="elliptic" is exact; the
       pyramid is about twice as fast and tracks within 1% after wheel radius calibration. -->
  <option timestep="0.002" integrator="implicitfast" jacobian="sparse" cone="pyramidal"/>

  <statistic center="0 0 0.2" extent="1.5"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <global azimuth="120" elevation="-25"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.35 0.38 0.42" rgb2="0.28 0.3 0.34" width="512" height="512"/>
    <material name="floor" texture="grid" texrepeat="1 1" texuniform="true" reflectance="0"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="floor" contype="1" conaffinity="6" group="0"/>
  </worldbody>

  <contact>
    <pair name="front_left_wheel_floor" geom1="front_left_wheel_collision" geom2="floor" condim="3" friction="0.01 1 0.005 0.0001 0.0001"/>
    <pair name="front_right_wheel_floor" geom1="front_right_wheel_collision" geom2="floor" condim="3" friction="0.01 1 0.005 0.0001 0.0001"/>
    <pair name="rear_left_wheel_floor" geom1="rear_left_wheel_collision" geom2="floor" condim="3" friction="0.01 1 0.005 0.0001 0.0001"/>
    <pair name="rear_right_wheel_floor" geom1="rear_right_wheel_collision" geom2="floor" condim="3" friction="0.01 1 0.005 0.0001 0.0001"/>
  </contact>
</mujoco>
