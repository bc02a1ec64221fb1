<!-- Cart-pole for swing-up: a free-spinning pole (no hinge limit) on a 4 m rail, with a
     weaker motor so that the policy must pump energy in rather than flick the pole up. -->
<mujoco model="cartpole_swingup">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option gravity="0 0 -9.81" integrator="RK4" timestep="0.01"/>
  <default>
    <geom contype="0" conaffinity="0" rgba="0.7 0.7 0 1"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1"/>
    <geom name="rail" type="capsule" pos="0 0 0" quat="0.707 0 0.707 0" size="0.02 2" rgba="0.3 0.3 0.7 1"/>
    <body name="cart" pos="0 0 0">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-1.8 1.8" damping="0.0005"/>
      <geom name="cart" type="box" size="0.2 0.15 0.1" mass="1"/>
      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0" limited="false" damping="0.0001"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0.001 0 1" size="0.045" mass="0.1" rgba="0 0.7 0.7 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="10" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
