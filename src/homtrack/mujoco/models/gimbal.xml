<!-- A three-axis gimbal: yaw (z), pitch (y) and roll (x) hinges in series, each with a motor, under
     gravity with the payload's centre of mass off the axes. Configuration group SO(2)^3 (the torus);
     the mass matrix depends on the pitch and roll angles. -->
<mujoco model="homtrack three-axis gimbal">
  <visual><headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>
  <asset><texture type="skybox" builtin="gradient" rgb1="0.92 0.93 0.96" rgb2="0.62 0.66 0.72" width="64" height="64"/></asset>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <body name="yaw_frame" pos="0 0 0.5">
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="0.5" diaginertia="0.01 0.01 0.008"/>
      <geom type="cylinder" size="0.12 0.02" rgba="0.5 0.5 0.5 1" contype="0" conaffinity="0"/>
      <body name="pitch_frame" pos="0 0 -0.1">
        <joint name="pitch" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="0.3" diaginertia="0.005 0.004 0.004"/>
        <geom type="box" size="0.1 0.02 0.02" rgba="0.2 0.6 0.3 1" contype="0" conaffinity="0"/>
        <body name="payload" pos="0 0 0">
          <joint name="roll" type="hinge" axis="1 0 0"/>
          <inertial pos="0.02 0.01 -0.03" mass="0.4" diaginertia="0.003 0.002 0.0025"/>
          <geom type="box" size="0.06 0.04 0.03" pos="0.02 0.01 -0.03" rgba="0.8 0.3 0.3 1" contype="0" conaffinity="0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="yaw" joint="yaw"/>
    <motor name="pitch" joint="pitch"/>
    <motor name="roll" joint="roll"/>
  </actuator>
</mujoco>
