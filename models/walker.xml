<!-- A planar bipedal walker: torso on a root slider x, slider z and hinge y, two legs of
     thigh, shin and foot, 6 motors. Dimensions, masses, gears and frictions are those of
     Gymnasium's walker2d_v5.xml (both feet 1.9, v5's fix of v4's), written in local
     coordinates, which compiles to numbers that differ from Gymnasium's in their last bits:
     it steps bit for bit as Walker2d-v5 over tests/tasks.rs's references, and parts by one
     bit after a few hundred steps of a trained gait (docs/TASKS.md). -->
<mujoco model="walker">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option integrator="RK4" timestep="0.002"/>
  <default>
    <joint armature="0.01" damping="0.1" limited="true"/>
    <geom conaffinity="0" condim="3" contype="1" density="1000" friction="0.7 0.1 0.1" rgba="0.8 0.6 0.4 1"/>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <light name="sun" cutoff="100" diffuse="1 1 1" dir="0 0 -1.3" directional="true" exponent="1" pos="0 0 1.3" specular="0.1 0.1 0.1"/>
    <geom name="floor" type="plane" conaffinity="1" condim="3" pos="0 0 0" size="40 40 40" rgba="0.8 0.9 0.8 1"/>
    <body name="torso" pos="0 0 1.25">
      <camera name="track" mode="trackcom" pos="0 -3 -0.25" xyaxes="1 0 0 0 0 1"/>
      <!-- rootz's ref makes qpos[1] the torso height, as in Walker2d-v5. -->
      <joint name="rootx" type="slide" armature="0" axis="1 0 0" damping="0" limited="false" stiffness="0"/>
      <joint name="rootz" type="slide" armature="0" axis="0 0 1" damping="0" limited="false" ref="1.25" stiffness="0"/>
      <joint name="rooty" type="hinge" armature="0" axis="0 1 0" damping="0" limited="false" stiffness="0"/>
      <geom name="torso_geom" type="capsule" friction="0.9" fromto="0 0 0.2 0 0 -0.2" size="0.05"/>
      <body name="thigh" pos="0 0 -0.2">
        <joint name="thigh_joint" type="hinge" axis="0 -1 0" range="-150 0"/>
        <geom name="thigh_geom" type="capsule" friction="0.9" fromto="0 0 0 0 0 -0.45" size="0.05"/>
        <body name="leg" pos="0 0 -0.45">
          <joint name="leg_joint" type="hinge" axis="0 -1 0" range="-150 0"/>
          <geom name="leg_geom" type="capsule" friction="0.9" fromto="0 0 0 0 0 -0.5" size="0.04"/>
          <body name="foot" pos="0 0 -0.5">
            <joint name="foot_joint" type="hinge" axis="0 -1 0" range="-45 45"/>
            <geom name="foot_geom" type="capsule" friction="1.9" fromto="0 0 0 0.2 0 0" size="0.06"/>
          </body>
        </body>
      </body>
      <body name="thigh_left" pos="0 0 -0.2">
        <joint name="thigh_left_joint" type="hinge" axis="0 -1 0" range="-150 0"/>
        <geom name="thigh_left_geom" type="capsule" friction="0.9" fromto="0 0 0 0 0 -0.45" size="0.05" rgba="0.7 0.3 0.6 1"/>
        <body name="leg_left" pos="0 0 -0.45">
          <joint name="leg_left_joint" type="hinge" axis="0 -1 0" range="-150 0"/>
          <geom name="leg_left_geom" type="capsule" friction="0.9" fromto="0 0 0 0 0 -0.5" size="0.04" rgba="0.7 0.3 0.6 1"/>
          <body name="foot_left" pos="0 0 -0.5">
            <joint name="foot_left_joint" type="hinge" axis="0 -1 0" range="-45 45"/>
            <geom name="foot_left_geom" type="capsule" friction="1.9" fromto="0 0 0 0.2 0 0" size="0.06" rgba="0.7 0.3 0.6 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="thigh_joint" gear="100" joint="thigh_joint"/>
    <motor name="leg_joint" gear="100" joint="leg_joint"/>
    <motor name="foot_joint" gear="100" joint="foot_joint"/>
    <motor name="thigh_left_joint" gear="100" joint="thigh_left_joint"/>
    <motor name="leg_left_joint" gear="100" joint="leg_left_joint"/>
    <motor name="foot_left_joint" gear="100" joint="foot_left_joint"/>
  </actuator>
</mujoco>
