<!-- A Crazyflie-2-like quadrotor with rotorpy 3.0's parameters (homtrack.quadrotor.crazyflie()):
     30 g, principal inertia (1.43e-5, 1.43e-5, 2.86e-5) kg m^2, rotors at (+-0.0304, +-0.0304) m
     in an X with alternating spin directions, each 0 to 0.14375 N (2500 rad/s) with drag moments
     0.0339 N m per N through gear[5]: an allocation of rank 4, thrust-to-weight 1.95. Written
     per rotor, as the issue's thrust-actuated vehicles are (MuJoCo Menagerie's cf2 drives the
     body's wrench directly instead). Contacts are off (there is no floor). -->
<mujoco model="homtrack crazyflie-like quadrotor">
  <compiler autolimits="true"/>
  <option timestep="0.002" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <visual><headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>
  <asset><texture type="skybox" builtin="gradient" rgb1="0.92 0.93 0.96" rgb2="0.62 0.66 0.72" width="64" height="64"/></asset>
  <default>
    <default class="cf">
      <geom mass="0" contype="0" conaffinity="0"/>
      <motor ctrlrange="0 0.14375"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 -1 4" dir="0 0.3 -1"/>
    <body name="cf2" pos="0 0 1" childclass="cf">
      <freejoint name="pose"/>
      <inertial pos="0 0 0" mass="0.03" diaginertia="1.43e-5 1.43e-5 2.86e-5"/>
      <geom type="box" size=".015 .015 .004" rgba="0.2 0.2 0.25 1"/>
      <geom type="capsule" fromto="-.03040559 -.03040559 0 .03040559 .03040559 0" size=".002" rgba="0.85 0.85 0.88 1"/>
      <geom type="capsule" fromto="-.03040559 .03040559 0 .03040559 -.03040559 0" size=".002" rgba="0.85 0.85 0.88 1"/>
      <geom type="cylinder" size=".023 .001" pos=".03040559 .03040559 .006" rgba="0.8 0.2 0.2 0.6"/>
      <geom type="cylinder" size=".023 .001" pos=".03040559 -.03040559 .006" rgba="0.8 0.2 0.2 0.6"/>
      <geom type="cylinder" size=".023 .001" pos="-.03040559 -.03040559 .006" rgba="0.3 0.3 0.35 0.6"/>
      <geom type="cylinder" size=".023 .001" pos="-.03040559 .03040559 .006" rgba="0.3 0.3 0.35 0.6"/>
      <site name="rotor1" pos=".03040559 .03040559 0"/>
      <site name="rotor2" pos=".03040559 -.03040559 0"/>
      <site name="rotor3" pos="-.03040559 -.03040559 0"/>
      <site name="rotor4" pos="-.03040559 .03040559 0"/>
    </body>
  </worldbody>
  <actuator>
    <motor class="cf" name="rotor1" site="rotor1" gear="0 0 1 0 0 .0339130434782609"/>
    <motor class="cf" name="rotor2" site="rotor2" gear="0 0 1 0 0 -.0339130434782609"/>
    <motor class="cf" name="rotor3" site="rotor3" gear="0 0 1 0 0 .0339130434782609"/>
    <motor class="cf" name="rotor4" site="rotor4" gear="0 0 1 0 0 -.0339130434782609"/>
  </actuator>
</mujoco>
