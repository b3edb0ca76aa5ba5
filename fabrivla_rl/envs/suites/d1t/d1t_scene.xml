<!--
  A D1-T-like desktop arm (six revolute joints and a parallel gripper) on a table with a
  cube, a tray and an optional path-adjacent obstacle. Authored for fabrivla-rl: no MJCF or
  URDF of the Unitree D1 / D1-T is available offline. Every dimension, limit, mass and gain
  below is an APPROXIMATION chosen for a desktop arm of ~0.5 m reach and ~2.4 kg (the class
  of the Unitree D1); none is taken from a Unitree drawing. The values and their reasons are
  tabled in fabrivla_rl/envs/suites/d1t/model.py and the README.

  World frame: z up, the table top at z = 0, the arm's base at the origin facing +x.
-->
<mujoco model="d1t_cube_to_tray">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <size memory="8M"/>

  <visual>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4" specular="0.1 0.1 0.1"/>
    <quality shadowsize="2048" offsamples="4"/>
    <global offwidth="640" offheight="480"/>
  </visual>

  <asset>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.52 0.40" rgb2="0.58 0.48 0.37" width="256" height="256" mark="edge" markrgb="0.55 0.45 0.35"/>
    <material name="table" texture="wood" texrepeat="6 6" specular="0.1" shininess="0.2"/>
    <texture name="floor" type="2d" builtin="flat" rgb1="0.35 0.35 0.38" width="16" height="16"/>
    <material name="floor" texture="floor"/>
    <material name="arm_white" rgba="0.88 0.88 0.90 1" specular="0.3" shininess="0.5"/>
    <material name="arm_dark" rgba="0.18 0.18 0.20 1" specular="0.2"/>
    <material name="cube" rgba="0.85 0.15 0.12 1" specular="0.2"/>
    <material name="tray" rgba="0.15 0.35 0.75 1" specular="0.1"/>
    <material name="obstacle" rgba="0.95 0.75 0.10 1" specular="0.2"/>
  </asset>

  <default>
    <geom solref="0.004 1" solimp="0.95 0.99 0.001" friction="1.0 0.005 0.0001"/>
    <joint damping="0.5" armature="0.02"/>
    <default class="arm_link">
      <geom type="capsule" material="arm_white" density="600"/>
    </default>
    <default class="finger">
      <geom type="box" material="arm_dark" friction="1.6 0.01 0.001" density="1500"/>
      <joint type="slide" axis="0 1 0" range="0 0.03" damping="2" armature="0.01"/>
    </default>
  </default>

  <worldbody>
    <light name="sun" directional="true" pos="0.2 -0.4 2.0" dir="-0.1 0.2 -1" diffuse="0.7 0.7 0.68" specular="0.2 0.2 0.2" castshadow="true"/>
    <light name="lamp" pos="0.35 0.0 1.2" dir="0 0 -1" diffuse="0.3 0.3 0.3" specular="0.1 0.1 0.1" cutoff="60" castshadow="false"/>
    <geom name="floor" type="plane" size="2 2 0.1" pos="0 0 -0.75" material="floor"/>
    <geom name="table" type="box" size="0.45 0.45 0.025" pos="0.25 0 -0.025" material="table"/>
    <body name="workspace_center" pos="0.27 0 0.02"/>
    <camera name="third_person" pos="0.62 -0.42 0.42" mode="targetbody" target="workspace_center" fovy="50"/>

    <!-- the arm: base column, waist (J1), shoulder (J2), elbow (J3), forearm roll (J4), wrist pitch (J5), wrist roll (J6) -->
    <body name="base" pos="0 0 0">
      <geom name="base_foot" type="cylinder" size="0.06 0.01" pos="0 0 0.01" material="arm_dark" mass="0.45"/>
      <geom name="base_column" type="cylinder" size="0.045 0.025" pos="0 0 0.045" material="arm_white" mass="0.35"/>
      <body name="link1" pos="0 0 0.07" gravcomp="1">
        <joint name="j1_waist" axis="0 0 1" range="-2.35 2.35"/>
        <geom name="link1_housing" type="cylinder" size="0.038 0.025" pos="0 0 0.02" material="arm_white" mass="0.30"/>
        <body name="link2" pos="0 0 0.045" gravcomp="1">
          <joint name="j2_shoulder" axis="0 1 0" range="-1.57 1.57"/>
          <geom name="link2_joint" type="cylinder" size="0.03 0.035" quat="0.7071 0.7071 0 0" material="arm_dark" mass="0.12"/>
          <geom name="link2_upper_arm" class="arm_link" size="0.024" fromto="0 0 0.03 0 0 0.19" mass="0.30"/>
          <body name="link3" pos="0 0 0.21" gravcomp="1">
            <joint name="j3_elbow" axis="0 1 0" range="-2.4 2.4"/>
            <geom name="link3_joint" type="cylinder" size="0.026 0.03" quat="0.7071 0.7071 0 0" material="arm_dark" mass="0.10"/>
            <geom name="link3_forearm" class="arm_link" size="0.021" fromto="0 0 0.03 0 0 0.10" mass="0.15"/>
            <body name="link4" pos="0 0 0.11" gravcomp="1">
              <joint name="j4_forearm_roll" axis="0 0 1" range="-2.6 2.6"/>
              <geom name="link4_forearm" class="arm_link" size="0.019" fromto="0 0 0.0 0 0 0.06" mass="0.12"/>
              <body name="link5" pos="0 0 0.08" gravcomp="1">
                <joint name="j5_wrist_pitch" axis="0 1 0" range="-1.9 1.9"/>
                <geom name="link5_joint" type="cylinder" size="0.02 0.024" quat="0.7071 0.7071 0 0" material="arm_dark" mass="0.06"/>
                <body name="link6" pos="0 0 0.035" gravcomp="1">
                  <joint name="j6_wrist_roll" axis="0 0 1" range="-2.6 2.6"/>
                  <geom name="gripper_palm" type="box" size="0.018 0.045 0.012" pos="0 0 0.012" material="arm_white" mass="0.10"/>
                  <camera name="wrist" pos="-0.045 0 0.0" xyaxes="0 -1 0 -1 0 0" fovy="75"/>
                  <site name="grip" pos="0 0 0.075" size="0.004" rgba="0 1 0 0"/>
                  <body name="finger_left" pos="0 0.004 0.024" gravcomp="1">
                    <joint name="finger_left" class="finger"/>
                    <geom name="finger_left_pad" class="finger" size="0.008 0.005 0.03" pos="0 0.005 0.03"/>
                  </body>
                  <body name="finger_right" pos="0 -0.004 0.024" gravcomp="1">
                    <joint name="finger_right" class="finger" axis="0 -1 0"/>
                    <geom name="finger_right_pad" class="finger" size="0.008 0.005 0.03" pos="0 -0.005 0.03"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <body name="cube" pos="0.27 -0.10 0.02">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="0.018 0.018 0.018" material="cube" mass="0.03" friction="1.2 0.01 0.001"/>
    </body>

    <body name="tray" pos="0.27 0.12 0" mocap="true">
      <geom name="tray_floor" type="box" size="0.065 0.065 0.004" pos="0 0 0.004" material="tray"/>
      <geom name="tray_wall_px" type="box" size="0.004 0.065 0.012" pos="0.061 0 0.016" material="tray"/>
      <geom name="tray_wall_nx" type="box" size="0.004 0.065 0.012" pos="-0.061 0 0.016" material="tray"/>
      <geom name="tray_wall_py" type="box" size="0.057 0.004 0.012" pos="0 0.061 0.016" material="tray"/>
      <geom name="tray_wall_ny" type="box" size="0.057 0.004 0.012" pos="0 -0.061 0.016" material="tray"/>
    </body>

    <body name="obstacle" pos="0.40 0.01 -0.5" mocap="true">
      <geom name="obstacle" type="box" size="0.025 0.025 0.07" pos="0 0 0.07" material="obstacle"/>
    </body>
  </worldbody>

  <contact>
    <exclude body1="base" body2="link1"/>
  </contact>

  <equality>
    <joint name="finger_coupling" joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="j1_waist" joint="j1_waist" kp="60" kv="3" ctrlrange="-2.35 2.35" forcerange="-10 10"/>
    <position name="j2_shoulder" joint="j2_shoulder" kp="80" kv="4" ctrlrange="-1.57 1.57" forcerange="-12 12"/>
    <position name="j3_elbow" joint="j3_elbow" kp="60" kv="3" ctrlrange="-2.4 2.4" forcerange="-10 10"/>
    <position name="j4_forearm_roll" joint="j4_forearm_roll" kp="25" kv="1" ctrlrange="-2.6 2.6" forcerange="-4 4"/>
    <position name="j5_wrist_pitch" joint="j5_wrist_pitch" kp="25" kv="1" ctrlrange="-1.9 1.9" forcerange="-4 4"/>
    <position name="j6_wrist_roll" joint="j6_wrist_roll" kp="15" kv="0.6" ctrlrange="-2.6 2.6" forcerange="-3 3"/>
    <position name="gripper" joint="finger_left" kp="300" kv="8" ctrlrange="0 0.03" forcerange="-6 6"/>
  </actuator>
</mujoco>
