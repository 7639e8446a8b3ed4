<!-- An X2-like quadrotor, written here in the style of MuJoCo Menagerie's Skydio X2: one free body
     of 1.325 kg whose mass sits in four rotor discs (0.25 kg each, two at z = 0.05 m and two at
     z = 0.08 m) and a 0.325 kg ellipsoid, so the centre of mass is 0.054 m above the body's origin
     and the inertia has a product term (x-z). Four motors push along the body's z axis from the
     rotor sites, 0 to 13 N each, with drag moments 0.0201 N m per N through gear[5]. As on the X2,
     the spin directions pair along y, so every rotor's yaw moment is a multiple of its roll lever:
     the allocation has rank 3 and yaw cannot be commanded on its own. Air density and viscosity
     as Menagerie's (MuJoCo's inertia-box drag); contacts are off (there is no floor). -->
<mujoco model="homtrack x2-like quadrotor">
  <compiler autolimits="true"/>
  <option timestep="0.002" integrator="RK4" gravity="0 0 -9.81" density="1.225" viscosity="1.8e-5">
    <flag contact="disable"/>
  </option>
  <visual><headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/></visual>
  <asset><texture type="skybox" builtin="gradient" rgb1="0.92 0.93 0.96" rgb2="0.62 0.66 0.72" width="64" height="64"/></asset>
  <default>
    <default class="x2">
      <geom mass="0" contype="0" conaffinity="0"/>
      <motor ctrlrange="0 13"/>
      <default class="rotor">
        <geom type="ellipsoid" size=".13 .13 .01" mass=".25" rgba="0.2 0.2 0.25 0.6"/>
      </default>
    </default>
  </default>
  <worldbody>
    <light pos="0 -1 4" dir="0 0.3 -1"/>
    <body name="x2" pos="0 0 1" childclass="x2">
      <freejoint name="pose"/>
      <geom type="ellipsoid" size=".16 .04 .02" pos="0 0 .02" mass=".325" rgba="0.85 0.85 0.88 1"/>
      <geom type="box" size=".06 .027 .02" pos=".04 0 .04" rgba="0.3 0.3 0.35 1"/>
      <geom type="capsule" fromto="-.14 -.18 .05 .14 .18 .08" size=".008" rgba="0.3 0.3 0.35 1"/>
      <geom type="capsule" fromto="-.14 .18 .05 .14 -.18 .08" size=".008" rgba="0.3 0.3 0.35 1"/>
      <geom name="rotor1" class="rotor" pos="-.14 -.18 .05"/>
      <geom name="rotor2" class="rotor" pos="-.14 .18 .05"/>
      <geom name="rotor3" class="rotor" pos=".14 .18 .08"/>
      <geom name="rotor4" class="rotor" pos=".14 -.18 .08"/>
      <geom type="sphere" size=".02" pos=".2 0 .03" rgba="0.8 0.2 0.2 1"/>
      <site name="thrust1" pos="-.14 -.18 .05"/>
      <site name="thrust2" pos="-.14 .18 .05"/>
      <site name="thrust3" pos=".14 .18 .08"/>
      <site name="thrust4" pos=".14 -.18 .08"/>
    </body>
  </worldbody>
  <actuator>
    <motor class="x2" name="thrust1" site="thrust1" gear="0 0 1 0 0 -.0201"/>
    <motor class="x2" name="thrust2" site="thrust2" gear="0 0 1 0 0 .0201"/>
    <motor class="x2" name="thrust3" site="thrust3" gear="0 0 1 0 0 .0201"/>
    <motor class="x2" name="thrust4" site="thrust4" gear="0 0 1 0 0 -.0201"/>
  </actuator>
</mujoco>
