<!-- Cart-pole with CartPole-v1's physics: a 1 kg cart on a 6 m rail pushed with ±10 N, a
     0.1 kg pole of length 1 m on a free hinge, no friction. -->
<mujoco model="cartpole_v1">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option gravity="0 0 -9.8" integrator="RK4" timestep="0.01"/>
  <default>
    <geom contype="0" conaffinity="0" rgba="0.7 0.7 0 1"/>
  </default>
  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1"/>
    <geom name="rail" type="capsule" pos="0 0 0" quat="0.707 0 0.707 0" size="0.02 3" rgba="0.3 0.3 0.7 1"/>
    <body name="cart" pos="0 0 0">
      <joint name="slider" type="slide" axis="1 0 0" limited="true" range="-3 3"/>
      <geom name="cart" type="box" size="0.2 0.1 0.05" mass="1"/>
      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0" limited="false"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 1" size="0.02" mass="0.1" rgba="0 0.7 0.7 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="slider" gear="1" ctrllimited="true" ctrlrange="-10 10"/>
  </actuator>
</mujoco>
