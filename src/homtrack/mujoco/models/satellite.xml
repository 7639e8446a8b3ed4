<!-- The axisymmetric satellite of Example axisymmetric_satellite_example: a rigid body on a ball
     joint with inertia diag(J1, J1, J3) = diag(1, 1, 0.6) kg m^2 about its centre of mass, and two
     torque actuators about the transverse body axes e1, e2 only (no torque about e3, the antenna
     axis). No gravity, no contacts. homtrack.mujoco.SatelliteController drives it. -->
<mujoco model="homtrack satellite">
  <visual><headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>
  <asset><texture type="skybox" builtin="gradient" rgb1="0.92 0.93 0.96" rgb2="0.62 0.66 0.72" width="64" height="64"/></asset>
  <option timestep="0.001" integrator="RK4" gravity="0 0 0">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <body name="satellite">
      <joint name="attitude" type="ball" damping="0"/>
      <inertial pos="0 0 0" mass="10" diaginertia="1 1 0.6"/>
      <geom type="cylinder" size="0.25 0.15" rgba="0.7 0.7 0.75 1" contype="0" conaffinity="0"/>
      <geom type="box" size="0.6 0.12 0.01" rgba="0.2 0.3 0.8 1" contype="0" conaffinity="0"/>
      <geom name="antenna" type="capsule" fromto="0 0 0.15 0 0 0.55" size="0.03" rgba="0.9 0.6 0.1 1"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="tau1" joint="attitude" gear="1 0 0"/>
    <motor name="tau2" joint="attitude" gear="0 1 0"/>
  </actuator>
</mujoco>
