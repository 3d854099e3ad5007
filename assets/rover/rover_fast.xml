<mujoco model="mecanum_rover_fast">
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
    <mesh name="rollers_ring_p" file="rollers_ring_p.stl"/>
    <mesh name="rollers_ring_m" file="rollers_ring_m.stl"/>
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
        <joint type="hinge" axis="0 0 1"
               damping="0.02" armature="0.0139449"/>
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
      <geom name="front_left_hub_visual" class="hub_visual" pos="0.17 0.18 0"/>
      <geom name="front_left_rollers_visual" class="rollers_static_visual" pos="0.17 0.18 0" mesh="rollers_ring_m"/>
      <body name="front_left_wheel" pos="0.17 0.18 0" zaxis="0.705834 0.705834 0.059964">
        <inertial pos="0 0 0" mass="0.56" diaginertia="0.0002351 0.0002351 0.000344901"/>
        <joint name="front_left_wheel_joint" class="wheel"/>
        <geom name="front_left_wheel_collision" class="fast_wheel_collision" pos="0 0 0.05"/>
      </body>
      <geom name="front_right_hub_visual" class="hub_visual" pos="0.17 -0.18 0"/>
      <geom name="front_right_rollers_visual" class="rollers_static_visual" pos="0.17 -0.18 0" mesh="rollers_ring_p"/>
      <body name="front_right_wheel" pos="0.17 -0.18 0" zaxis="-0.705834 0.705834 0.059964">
        <inertial pos="0 0 0" mass="0.56" diaginertia="0.0002351 0.0002351 0.000344901"/>
        <joint name="front_right_wheel_joint" class="wheel"/>
        <geom name="front_right_wheel_collision" class="fast_wheel_collision" pos="0 0 0.05"/>
      </body>
      <geom name="rear_left_hub_visual" class="hub_visual" pos="-0.17 0.18 0"/>
      <geom name="rear_left_rollers_visual" class="rollers_static_visual" pos="-0.17 0.18 0" mesh="rollers_ring_p"/>
      <body name="rear_left_wheel" pos="-0.17 0.18 0" zaxis="-0.705834 0.705834 0.059964">
        <inertial pos="0 0 0" mass="0.56" diaginertia="0.0002351 0.0002351 0.000344901"/>
        <joint name="rear_left_wheel_joint" class="wheel"/>
        <geom name="rear_left_wheel_collision" class="fast_wheel_collision" pos="0 0 0.05"/>
      </body>
      <geom name="rear_right_hub_visual" class="hub_visual" pos="-0.17 -0.18 0"/>
      <geom name="rear_right_rollers_visual" class="rollers_static_visual" pos="-0.17 -0.18 0" mesh="rollers_ring_m"/>
      <body name="rear_right_wheel" pos="-0.17 -0.18 0" zaxis="0.705834 0.705834 0.059964">
        <inertial pos="0 0 0" mass="0.56" diaginertia="0.0002351 0.0002351 0.000344901"/>
        <joint name="rear_right_wheel_joint" class="wheel"/>
        <geom name="rear_right_wheel_collision" class="fast_wheel_collision" pos="0 0 0.05"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor name="front_left_wheel_motor" class="wheel_motor" joint="front_left_wheel_joint" gear="1.41421356237"/>
    <motor name="front_right_wheel_motor" class="wheel_motor" joint="front_right_wheel_joint" gear="1.41421356237"/>
    <motor name="rear_left_wheel_motor" class="wheel_motor" joint="rear_left_wheel_joint" gear="1.41421356237"/>
    <motor name="rear_right_wheel_motor" class="wheel_motor" joint="rear_right_wheel_joint" gear="1.41421356237"/>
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
    <key name="home" qpos="0 0 0.0491 1 0 0 0 0 0 0 0"/>
  </keyframe>
</mujoco>
