<!-- A 7-joint arm written here in the style of MuJoCo Menagerie's Franka Panda (panda_nohand):
     Panda-like kinematics (joint axes z y z -y z -y z, link offsets 0.333, 0.316, 0.0825, 0.384,
     0.088, 0.107 m), each hinge limited to the Panda's range, with armature 0.1 and damping 1,
     driven by position servos as Menagerie writes them (general actuators, gainprm = kp, biasprm =
     0 -kp -kv; kp 4500 / kv 450 on the first four joints, 2000 / 200 on the last three), control
     ranges equal to the joint ranges and force ranges of 87 and 12 N m; capsule collision geoms
     on every link (adjacent links are filtered as parent and child, the base and link1 by an
     exclude); the implicitfast integrator
     at 2 ms, as Menagerie ships it. -->
<mujoco model="homtrack 7-joint arm">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <visual><headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>
  <asset><texture type="skybox" builtin="gradient" rgb1="0.92 0.93 0.96" rgb2="0.62 0.66 0.72" width="64" height="64"/></asset>
  <default>
    <default class="arm">
      <joint type="hinge" armature="0.1" damping="1"/>
      <geom type="capsule" size="0.055" rgba="0.92 0.92 0.95 1"/>
      <general dyntype="none" biastype="affine" gainprm="4500" biasprm="0 -4500 -450" forcerange="-87 87"/>
      <default class="wrist">
        <general gainprm="2000" biasprm="0 -2000 -200" forcerange="-12 12"/>
      </default>
    </default>
  </default>
  <worldbody>
    <light pos="0 -1 3" dir="0 0.3 -1"/>
    <body name="link0" childclass="arm">
      <geom fromto="0 0 0 0 0 0.1" size="0.07" rgba="0.3 0.3 0.35 1"/>
      <body name="link1" pos="0 0 0.333">
        <joint name="joint1" axis="0 0 1" range="-2.8973 2.8973"/>
        <inertial pos="0 -0.03 -0.12" mass="4.97" diaginertia="0.70 0.70 0.009"/>
        <geom fromto="0 0 -0.2 0 0 -0.03"/>
        <body name="link2">
          <joint name="joint2" axis="0 1 0" range="-1.7628 1.7628"/>
          <inertial pos="0 -0.07 0.03" mass="0.65" diaginertia="0.008 0.028 0.025"/>
          <geom fromto="0 0 0.03 0 0 0.25"/>
          <body name="link3" pos="0 0 0.316">
            <joint name="joint3" axis="0 0 1" range="-2.8973 2.8973"/>
            <inertial pos="0.044 0.025 -0.04" mass="3.23" diaginertia="0.037 0.036 0.011"/>
            <geom fromto="0.0825 0 -0.06 0.0825 0 0.04" size="0.05"/>
            <body name="link4" pos="0.0825 0 0">
              <joint name="joint4" axis="0 -1 0" range="-3.0718 -0.0698"/>
              <inertial pos="-0.039 0.028 0.04" mass="3.59" diaginertia="0.026 0.019 0.029"/>
              <geom fromto="-0.0825 0 0.06 -0.0825 0 0.3" size="0.05"/>
              <body name="link5" pos="-0.0825 0 0.384">
                <joint name="joint5" axis="0 0 1" range="-2.8973 2.8973"/>
                <inertial pos="0 0.04 -0.11" mass="1.23" diaginertia="0.036 0.028 0.009"/>
                <geom fromto="0 0 -0.1 0 0 0.02" size="0.045"/>
                <body name="link6">
                  <joint name="joint6" axis="0 -1 0" range="-0.0175 3.7525"/>
                  <inertial pos="0.051 0.009 0.011" mass="1.67" diaginertia="0.002 0.004 0.005"/>
                  <geom fromto="0.088 0 -0.02 0.088 0 0.05" size="0.045"/>
                  <body name="link7" pos="0.088 0 -0.107">
                    <joint name="joint7" axis="0 0 1" range="-2.8973 2.8973"/>
                    <inertial pos="0 0 0.08" mass="0.74" diaginertia="0.013 0.01 0.005"/>
                    <geom fromto="0 0 0.0 0 0 -0.05" size="0.04" rgba="0.3 0.3 0.35 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <!-- link0 is welded to the world, so MuJoCo's parent filter does not cover it and link1 -->
    <exclude body1="link0" body2="link1"/>
  </contact>
  <actuator>
    <general class="arm" name="actuator1" joint="joint1" ctrlrange="-2.8973 2.8973"/>
    <general class="arm" name="actuator2" joint="joint2" ctrlrange="-1.7628 1.7628"/>
    <general class="arm" name="actuator3" joint="joint3" ctrlrange="-2.8973 2.8973"/>
    <general class="arm" name="actuator4" joint="joint4" ctrlrange="-3.0718 -0.0698"/>
    <general class="wrist" name="actuator5" joint="joint5" ctrlrange="-2.8973 2.8973"/>
    <general class="wrist" name="actuator6" joint="joint6" ctrlrange="-0.0175 3.7525"/>
    <general class="wrist" name="actuator7" joint="joint7" ctrlrange="-2.8973 2.8973"/>
  </actuator>
  <keyframe>
    <key name="home" qpos="0 0 0 -1.57079 0 1.57079 -0.7853" ctrl="0 0 0 -1.57079 0 1.57079 -0.7853"/>
  </keyframe>
</mujoco>
