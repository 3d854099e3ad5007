<mujoco model="mecanum_rover">
  <compiler angle="radian" meshdir="assets" autolimits="true"/>

  <asset>
    <material name="chassis_paint" rgba="0.15 0.17 0.2 1"/>
    <material name="aluminium" rgba="0.7 0.72 0.75 1"/>
    <material name="rubber" rgba="0.05 0.05 0.05 1"/>
    <material name="lidar_housing" rgba="0.1 0.1 0.1 1"/>
    <mesh name="chassis" file="chassis.stl"/>
    <mesh name="mast" file="mast.stl"/>
    <mesh name="lidar" file="lidar.stl"/>
    <mesh name="wheel_hub" file="wheel_hub.stl"/>
    <mesh name="roller_10" file="roller_10.stl"/>
  </asset>

  <default>
    <default class="rover">
      <default class="visual">
        <geom type="mesh" contype="0" conaffinity="0" group="2" density="0"/>
        <default class="hub_visual">
          <geom mesh="wheel_hub" material="aluminium"/>
        </default>
        <default class="roller_visual">
          <geom material="rubber"/>
        </default>
        <default class="rollers_static_visual">
          <geom material="rubber"/>
        </default>
      </default>
      <default class="collision">
        <geom group="3" density="0" rgba="0.8 0.3 0.3 0.5"/>
        <default class="chassis_collision">
          <geom type="box" contype="4" conaffinity="24"/>
        </default>
        <default class="roller_collision">
          <geom type="sphere" size="0.02" contype="0" conaffinity="0"
                condim="3" friction="1 0.005 0.0001"/>
        </default>
        <default class="fast_wheel_collision">
          <geom type="capsule" size="0.05 0.05" contype="0" conaffinity="0"/>
        </default>
      </default>
      <default class="wheel">
        <joint type="hinge" axis="0 1 0"
               damping="0.01" armature="0.0068"/>
      </default>
      <default class="roller">
        <joint type="hinge" axis="0 0 1" damping="0.0001"
               armature="1e-05"/>
      </default>
      <default class="wheel_motor">
        <motor ctrlrange="-1.5 1.5"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" pos="0 0 0.05" childclass="rover">
      <freejoint name="root"/>
      <inertial pos="8.81349e-21 -7.33005e-21 0.0254405" mass="12.43" fullinertia="0.106697 0.219144 0.265581 -1.29686e-22 -3.7418e-20 2.78717e-20"/>
      <geom name="chassis_visual" class="visual" mesh="chassis" material="chassis_paint"/>
      <geom name="mast_visual" class="visual" mesh="mast" material="aluminium"/>
      <geom name="lidar_visual" class="visual" mesh="lidar" material="lidar_housing"/>
      <geom name="chassis_collision" class="chassis_collision"
            size="0.22 0.2 0.045"
            pos="0 0 0.015"/>
      <geom name="mast_collision" class="chassis_collision" type="cylinder"
            size="0.015 0.145"
            pos="0 0 0.205"/>
      <site name="lidar" pos="0 0 0.35" size="0.01" group="2"/>
      <site name="imu" pos="0 0 0.015" size="0.01" group="2"/>
      <body name="front_left_wheel" pos="0.17 0.18 0">
        <inertial pos="-3.92591e-19 0 1.22585e-18" mass="0.4" fullinertia="0.000142757 0.000178847 0.000142757 -1.37407e-21 -1.03055e-21 -4.20973e-22"/>
        <joint name="front_left_wheel_joint" class="wheel"/>
        <geom name="front_left_hub_visual" class="hub_visual"/>
          <body name="front_left_roller_00" pos="0 0 -0.03" zaxis="1 -1 0">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_00_joint" class="roller"/>
            <geom name="front_left_roller_00_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_00_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_01" pos="0.0176336 0 -0.0242705" zaxis="0.809017 -1 0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_01_joint" class="roller"/>
            <geom name="front_left_roller_01_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_01_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_02" pos="0.0285317 0 -0.00927051" zaxis="0.309017 -1 0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_02_joint" class="roller"/>
            <geom name="front_left_roller_02_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_02_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_03" pos="0.0285317 0 0.00927051" zaxis="-0.309017 -1 0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_03_joint" class="roller"/>
            <geom name="front_left_roller_03_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_03_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_04" pos="0.0176336 0 0.0242705" zaxis="-0.809017 -1 0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_04_joint" class="roller"/>
            <geom name="front_left_roller_04_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_04_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_05" pos="3.67394e-18 0 0.03" zaxis="-1 -1 1.22465e-16">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_05_joint" class="roller"/>
            <geom name="front_left_roller_05_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_05_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_06" pos="-0.0176336 0 0.0242705" zaxis="-0.809017 -1 -0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_06_joint" class="roller"/>
            <geom name="front_left_roller_06_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_06_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_07" pos="-0.0285317 0 0.00927051" zaxis="-0.309017 -1 -0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_07_joint" class="roller"/>
            <geom name="front_left_roller_07_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_07_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_08" pos="-0.0285317 0 -0.00927051" zaxis="0.309017 -1 -0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_08_joint" class="roller"/>
            <geom name="front_left_roller_08_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_08_collision" class="roller_collision"/>
          </body>
          <body name="front_left_roller_09" pos="-0.0176336 0 -0.0242705" zaxis="0.809017 -1 -0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_left_roller_09_joint" class="roller"/>
            <geom name="front_left_roller_09_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_left_roller_09_collision" class="roller_collision"/>
          </body>
      </body>
      <body name="front_right_wheel" pos="0.17 -0.18 0">
        <inertial pos="-3.92591e-19 0 1.22585e-18" mass="0.4" fullinertia="0.000142757 0.000178847 0.000142757 -1.37407e-21 -1.03055e-21 -4.20973e-22"/>
        <joint name="front_right_wheel_joint" class="wheel"/>
        <geom name="front_right_hub_visual" class="hub_visual"/>
          <body name="front_right_roller_00" pos="0 0 -0.03" zaxis="1 1 0">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_00_joint" class="roller"/>
            <geom name="front_right_roller_00_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_00_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_01" pos="0.0176336 0 -0.0242705" zaxis="0.809017 1 0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_01_joint" class="roller"/>
            <geom name="front_right_roller_01_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_01_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_02" pos="0.0285317 0 -0.00927051" zaxis="0.309017 1 0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_02_joint" class="roller"/>
            <geom name="front_right_roller_02_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_02_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_03" pos="0.0285317 0 0.00927051" zaxis="-0.309017 1 0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_03_joint" class="roller"/>
            <geom name="front_right_roller_03_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_03_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_04" pos="0.0176336 0 0.0242705" zaxis="-0.809017 1 0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_04_joint" class="roller"/>
            <geom name="front_right_roller_04_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_04_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_05" pos="3.67394e-18 0 0.03" zaxis="-1 1 1.22465e-16">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_05_joint" class="roller"/>
            <geom name="front_right_roller_05_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_05_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_06" pos="-0.0176336 0 0.0242705" zaxis="-0.809017 1 -0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_06_joint" class="roller"/>
            <geom name="front_right_roller_06_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_06_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_07" pos="-0.0285317 0 0.00927051" zaxis="-0.309017 1 -0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_07_joint" class="roller"/>
            <geom name="front_right_roller_07_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_07_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_08" pos="-0.0285317 0 -0.00927051" zaxis="0.309017 1 -0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_08_joint" class="roller"/>
            <geom name="front_right_roller_08_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_08_collision" class="roller_collision"/>
          </body>
          <body name="front_right_roller_09" pos="-0.0176336 0 -0.0242705" zaxis="0.809017 1 -0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="front_right_roller_09_joint" class="roller"/>
            <geom name="front_right_roller_09_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="front_right_roller_09_collision" class="roller_collision"/>
          </body>
      </body>
      <body name="rear_left_wheel" pos="-0.17 0.18 0">
        <inertial pos="-3.92591e-19 0 1.22585e-18" mass="0.4" fullinertia="0.000142757 0.000178847 0.000142757 -1.37407e-21 -1.03055e-21 -4.20973e-22"/>
        <joint name="rear_left_wheel_joint" class="wheel"/>
        <geom name="rear_left_hub_visual" class="hub_visual"/>
          <body name="rear_left_roller_00" pos="0 0 -0.03" zaxis="1 1 0">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_00_joint" class="roller"/>
            <geom name="rear_left_roller_00_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_00_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_01" pos="0.0176336 0 -0.0242705" zaxis="0.809017 1 0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_01_joint" class="roller"/>
            <geom name="rear_left_roller_01_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_01_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_02" pos="0.0285317 0 -0.00927051" zaxis="0.309017 1 0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_02_joint" class="roller"/>
            <geom name="rear_left_roller_02_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_02_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_03" pos="0.0285317 0 0.00927051" zaxis="-0.309017 1 0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_03_joint" class="roller"/>
            <geom name="rear_left_roller_03_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_03_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_04" pos="0.0176336 0 0.0242705" zaxis="-0.809017 1 0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_04_joint" class="roller"/>
            <geom name="rear_left_roller_04_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_04_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_05" pos="3.67394e-18 0 0.03" zaxis="-1 1 1.22465e-16">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_05_joint" class="roller"/>
            <geom name="rear_left_roller_05_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_05_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_06" pos="-0.0176336 0 0.0242705" zaxis="-0.809017 1 -0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_06_joint" class="roller"/>
            <geom name="rear_left_roller_06_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_06_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_07" pos="-0.0285317 0 0.00927051" zaxis="-0.309017 1 -0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_07_joint" class="roller"/>
            <geom name="rear_left_roller_07_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_07_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_08" pos="-0.0285317 0 -0.00927051" zaxis="0.309017 1 -0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_08_joint" class="roller"/>
            <geom name="rear_left_roller_08_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_08_collision" class="roller_collision"/>
          </body>
          <body name="rear_left_roller_09" pos="-0.0176336 0 -0.0242705" zaxis="0.809017 1 -0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_left_roller_09_joint" class="roller"/>
            <geom name="rear_left_roller_09_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_left_roller_09_collision" class="roller_collision"/>
          </body>
      </body>
      <body name="rear_right_wheel" pos="-0.17 -0.18 0">
        <inertial pos="-3.92591e-19 0 1.22585e-18" mass="0.4" fullinertia="0.000142757 0.000178847 0.000142757 -1.37407e-21 -1.03055e-21 -4.20973e-22"/>
        <joint name="rear_right_wheel_joint" class="wheel"/>
        <geom name="rear_right_hub_visual" class="hub_visual"/>
          <body name="rear_right_roller_00" pos="0 0 -0.03" zaxis="1 -1 0">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_00_joint" class="roller"/>
            <geom name="rear_right_roller_00_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_00_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_01" pos="0.0176336 0 -0.0242705" zaxis="0.809017 -1 0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_01_joint" class="roller"/>
            <geom name="rear_right_roller_01_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_01_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_02" pos="0.0285317 0 -0.00927051" zaxis="0.309017 -1 0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_02_joint" class="roller"/>
            <geom name="rear_right_roller_02_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_02_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_03" pos="0.0285317 0 0.00927051" zaxis="-0.309017 -1 0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_03_joint" class="roller"/>
            <geom name="rear_right_roller_03_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_03_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_04" pos="0.0176336 0 0.0242705" zaxis="-0.809017 -1 0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_04_joint" class="roller"/>
            <geom name="rear_right_roller_04_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_04_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_05" pos="3.67394e-18 0 0.03" zaxis="-1 -1 1.22465e-16">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_05_joint" class="roller"/>
            <geom name="rear_right_roller_05_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_05_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_06" pos="-0.0176336 0 0.0242705" zaxis="-0.809017 -1 -0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_06_joint" class="roller"/>
            <geom name="rear_right_roller_06_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_06_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_07" pos="-0.0285317 0 0.00927051" zaxis="-0.309017 -1 -0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_07_joint" class="roller"/>
            <geom name="rear_right_roller_07_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_07_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_08" pos="-0.0285317 0 -0.00927051" zaxis="0.309017 -1 -0.951057">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_08_joint" class="roller"/>
            <geom name="rear_right_roller_08_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_08_collision" class="roller_collision"/>
          </body>
          <body name="rear_right_roller_09" pos="-0.0176336 0 -0.0242705" zaxis="0.809017 -1 -0.587785">
            <inertial pos="5.42101e-20 -2.1684e-19 0" mass="0.016" fullinertia="1.86324e-06 1.86324e-06 2.5476e-06 -2.35702e-23 1.60967e-23 3.67924e-23"/>
            <joint name="rear_right_roller_09_joint" class="roller"/>
            <geom name="rear_right_roller_09_visual" class="roller_visual" mesh="roller_10"/>
            <geom name="rear_right_roller_09_collision" class="roller_collision"/>
          </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="front_left_wheel_motor" class="wheel_motor" joint="front_left_wheel_joint" gear="1"/>
    <motor name="front_right_wheel_motor" class="wheel_motor" joint="front_right_wheel_joint" gear="1"/>
    <motor name="rear_left_wheel_motor" class="wheel_motor" joint="rear_left_wheel_joint" gear="1"/>
    <motor name="rear_right_wheel_motor" class="wheel_motor" joint="rear_right_wheel_joint" gear="1"/>
  </actuator>

  <sensor>
    <actuatorpos name="front_left_wheel_encoder" actuator="front_left_wheel_motor"/>
    <actuatorvel name="front_left_wheel_speed" actuator="front_left_wheel_motor"/>
    <actuatorpos name="front_right_wheel_encoder" actuator="front_right_wheel_motor"/>
    <actuatorvel name="front_right_wheel_speed" actuator="front_right_wheel_motor"/>
    <actuatorpos name="rear_left_wheel_encoder" actuator="rear_left_wheel_motor"/>
    <actuatorvel name="rear_left_wheel_speed" actuator="rear_left_wheel_motor"/>
    <actuatorpos name="rear_right_wheel_encoder" actuator="rear_right_wheel_motor"/>
    <actuatorvel name="rear_right_wheel_speed" actuator="rear_right_wheel_motor"/>
    <framepos name="chassis_pos" objtype="site" objname="imu"/>
    <framequat name="chassis_quat" objtype="site" objname="imu"/>
  </sensor>

  <keyframe>
    <key name="home" qpos="0 0 0.0491 1 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
