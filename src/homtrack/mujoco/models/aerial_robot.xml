<!-- The omnidirectional aerial robot (the paper's Example 4): a free rigid body of mass 1.5 kg and
     principal inertia diag(0.03, 0.04, 0.05) kg m^2 under gravity, with six actuators producing an
     arbitrary body-frame wrench (force along and torque about the body axes of the site "hub").
     The configuration group is R^3 x SO(3): MuJoCo's free joint, with qvel = (world linear
     velocity, body angular velocity). -->
<mujoco model="homtrack aerial robot">
  <visual><headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>
  <asset><texture type="skybox" builtin="gradient" rgb1="0.92 0.93 0.96" rgb2="0.62 0.66 0.72" width="64" height="64"/></asset>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1"/>
    <body name="robot">
      <freejoint name="pose"/>
      <inertial pos="0 0 0" mass="1.5" diaginertia="0.03 0.04 0.05"/>
      <site name="hub" pos="0 0 0"/>
      <geom type="sphere" size="0.08" rgba="0.3 0.3 0.35 1" contype="0" conaffinity="0"/>
      <geom type="capsule" fromto="-0.25 0 0 0.25 0 0" size="0.015" rgba="0.8 0.2 0.2 1" contype="0" conaffinity="0"/>
      <geom type="capsule" fromto="0 -0.25 0 0 0.25 0" size="0.015" rgba="0.2 0.7 0.2 1" contype="0" conaffinity="0"/>
      <geom type="capsule" fromto="0 0 -0.15 0 0 0.15" size="0.015" rgba="0.2 0.3 0.8 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="fx" site="hub" gear="1 0 0 0 0 0"/>
    <motor name="fy" site="hub" gear="0 1 0 0 0 0"/>
    <motor name="fz" site="hub" gear="0 0 1 0 0 0"/>
    <motor name="tx" site="hub" gear="0 0 0 1 0 0"/>
    <motor name="ty" site="hub" gear="0 0 0 0 1 0"/>
    <motor name="tz" site="hub" gear="0 0 0 0 0 1"/>
  </actuator>
</mujoco>
