<!-- A spherical double pendulum under gravity: two links on ball joints (configuration group
     SO(3) x SO(3), each factor the link's rotation relative to its parent), three torque motors per
     joint. The mass matrix M(q) couples the links and changes with q, and gravity acts: Remark 1's
     case, handled by homtrack.mujoco.TrackingController through MuJoCo's own M(q) and qfrc_bias. -->
<mujoco model="homtrack spherical double pendulum">
  <visual><headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>
  <asset><texture type="skybox" builtin="gradient" rgb1="0.92 0.93 0.96" rgb2="0.62 0.66 0.72" width="64" height="64"/></asset>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <body name="link1" pos="0 0 1.5">
      <joint name="shoulder" type="ball"/>
      <inertial pos="0 0 -0.3" mass="1.0" diaginertia="0.03 0.03 0.004"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.6" size="0.03" rgba="0.2 0.4 0.8 1" contype="0" conaffinity="0"/>
      <body name="link2" pos="0 0 -0.6">
        <joint name="elbow" type="ball"/>
        <inertial pos="0 0 -0.25" mass="0.6" diaginertia="0.013 0.013 0.002"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.025" rgba="0.8 0.4 0.2 1" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="shoulder_x" joint="shoulder" gear="1 0 0"/>
    <motor name="shoulder_y" joint="shoulder" gear="0 1 0"/>
    <motor name="shoulder_z" joint="shoulder" gear="0 0 1"/>
    <motor name="elbow_x" joint="elbow" gear="1 0 0"/>
    <motor name="elbow_y" joint="elbow" gear="0 1 0"/>
    <motor name="elbow_z" joint="elbow" gear="0 0 1"/>
  </actuator>
</mujoco>
