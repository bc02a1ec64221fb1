<!-- A 3D humanoid: torso with head, abdomen (3 hinges), two legs (hip x/z/y, knee) and two
     arms (two shoulder hinges, elbow), 17 motors, a floor and contacts. Its kinematics,
     masses, gears and solver settings follow Gymnasium's Humanoid-v5 model so that returns
     compare with published PPO numbers. -->
<mujoco model="humanoid">
  <compiler angle="degree" inertiafromgeom="true"/>
  <option integrator="RK4" iterations="50" solver="PGS" timestep="0.003"/>
  <default>
    <joint armature="1" damping="1" limited="true"/>
    <geom conaffinity="1" condim="1" contype="1" margin="0.001" rgba="0.8 0.6 0.4 1"/>
    <motor ctrllimited="true" ctrlrange="-0.4 0.4"/>
  </default>
  <visual>
    <map fogend="5" fogstart="3"/>
  </visual>
  <worldbody>
    <light name="sun" cutoff="100" diffuse="1 1 1" dir="0 0 -1.3" directional="true" exponent="1" pos="0 0 1.3" specular="0.1 0.1 0.1"/>
    <geom name="floor" type="plane" condim="3" friction="1 0.1 0.1" pos="0 0 0" size="20 20 0.125" rgba="0.8 0.9 0.8 1"/>
    <body name="torso" pos="0 0 1.4">
      <camera name="track" mode="trackcom" pos="0 -4 0" xyaxes="1 0 0 0 0 1"/>
      <joint name="root" type="free" armature="0" damping="0" limited="false" pos="0 0 0" stiffness="0"/>
      <geom name="torso1" type="capsule" fromto="0 -0.07 0 0 0.07 0" size="0.07"/>
      <geom name="head" type="sphere" pos="0 0 0.19" size="0.09"/>
      <geom name="uwaist" type="capsule" fromto="-0.01 -0.06 -0.12 -0.01 0.06 -0.12" size="0.06"/>
      <body name="lwaist" pos="-0.01 0 -0.260" quat="1.000 0 -0.002 0">
        <geom name="lwaist" type="capsule" fromto="0 -0.06 0 0 0.06 0" size="0.06"/>
        <joint name="abdomen_z" type="hinge" armature="0.02" axis="0 0 1" damping="5" pos="0 0 0.065" range="-45 45" stiffness="20"/>
        <joint name="abdomen_y" type="hinge" armature="0.02" axis="0 1 0" damping="5" pos="0 0 0.065" range="-75 30" stiffness="10"/>
        <body name="pelvis" pos="0 0 -0.165" quat="1.000 0 -0.002 0">
          <joint name="abdomen_x" type="hinge" armature="0.02" axis="1 0 0" damping="5" pos="0 0 0.1" range="-35 35" stiffness="10"/>
          <geom name="butt" type="capsule" fromto="-0.02 -0.07 0 -0.02 0.07 0" size="0.09"/>
          <body name="right_thigh" pos="0 -0.1 -0.04">
            <joint name="right_hip_x" type="hinge" armature="0.01" axis="1 0 0" damping="5" pos="0 0 0" range="-25 5" stiffness="10"/>
            <joint name="right_hip_z" type="hinge" armature="0.01" axis="0 0 1" damping="5" pos="0 0 0" range="-60 35" stiffness="10"/>
            <joint name="right_hip_y" type="hinge" armature="0.0080" axis="0 1 0" damping="5" pos="0 0 0" range="-110 20" stiffness="20"/>
            <geom name="right_thigh1" type="capsule" fromto="0 0 0 0 0.01 -0.34" size="0.06"/>
            <body name="right_shin" pos="0 0.01 -0.403">
              <joint name="right_knee" type="hinge" armature="0.0060" axis="0 -1 0" pos="0 0 0.02" range="-160 -2"/>
              <geom name="right_shin1" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.049"/>
              <body name="right_foot" pos="0 0 -0.45">
                <geom name="right_foot" type="sphere" pos="0 0 0.1" size="0.075"/>
              </body>
            </body>
          </body>
          <body name="left_thigh" pos="0 0.1 -0.04">
            <joint name="left_hip_x" type="hinge" armature="0.01" axis="-1 0 0" damping="5" pos="0 0 0" range="-25 5" stiffness="10"/>
            <joint name="left_hip_z" type="hinge" armature="0.01" axis="0 0 -1" damping="5" pos="0 0 0" range="-60 35" stiffness="10"/>
            <joint name="left_hip_y" type="hinge" armature="0.01" axis="0 1 0" damping="5" pos="0 0 0" range="-110 20" stiffness="20"/>
            <geom name="left_thigh1" type="capsule" fromto="0 0 0 0 -0.01 -0.34" size="0.06"/>
            <body name="left_shin" pos="0 -0.01 -0.403">
              <joint name="left_knee" type="hinge" armature="0.0060" axis="0 -1 0" pos="0 0 0.02" range="-160 -2" stiffness="1"/>
              <geom name="left_shin1" type="capsule" fromto="0 0 0 0 0 -0.3" size="0.049"/>
              <body name="left_foot" pos="0 0 -0.45">
                <geom name="left_foot" type="sphere" pos="0 0 0.1" size="0.075"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="right_upper_arm" pos="0 -0.17 0.06">
        <joint name="right_shoulder1" type="hinge" armature="0.0068" axis="2 1 1" pos="0 0 0" range="-85 60" stiffness="1"/>
        <joint name="right_shoulder2" type="hinge" armature="0.0051" axis="0 -1 1" pos="0 0 0" range="-85 60" stiffness="1"/>
        <geom name="right_uarm1" type="capsule" fromto="0 0 0 0.16 -0.16 -0.16" size="0.04 0.16"/>
        <body name="right_lower_arm" pos="0.18 -0.18 -0.18">
          <joint name="right_elbow" type="hinge" armature="0.0028" axis="0 -1 1" pos="0 0 0" range="-90 50" stiffness="0"/>
          <geom name="right_larm" type="capsule" fromto="0.01 0.01 0.01 0.17 0.17 0.17" size="0.031"/>
          <geom name="right_hand" type="sphere" pos="0.18 0.18 0.18" size="0.04"/>
        </body>
      </body>
      <body name="left_upper_arm" pos="0 0.17 0.06">
        <joint name="left_shoulder1" type="hinge" armature="0.0068" axis="2 -1 1" pos="0 0 0" range="-60 85" stiffness="1"/>
        <joint name="left_shoulder2" type="hinge" armature="0.0051" axis="0 1 1" pos="0 0 0" range="-60 85" stiffness="1"/>
        <geom name="left_uarm1" type="capsule" fromto="0 0 0 0.16 0.16 -0.16" size="0.04 0.16"/>
        <body name="left_lower_arm" pos="0.18 0.18 -0.18">
          <joint name="left_elbow" type="hinge" armature="0.0028" axis="0 -1 -1" pos="0 0 0" range="-90 50" stiffness="0"/>
          <geom name="left_larm" type="capsule" fromto="0.01 -0.01 0.01 0.17 -0.17 0.17" size="0.031"/>
          <geom name="left_hand" type="sphere" pos="0.18 -0.18 0.18" size="0.04"/>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="left_hipknee">
      <joint coef="-1" joint="left_hip_y"/>
      <joint coef="1" joint="left_knee"/>
    </fixed>
    <fixed name="right_hipknee">
      <joint coef="-1" joint="right_hip_y"/>
      <joint coef="1" joint="right_knee"/>
    </fixed>
  </tendon>
  <actuator>
    <motor name="abdomen_y" gear="100" joint="abdomen_y"/>
    <motor name="abdomen_z" gear="100" joint="abdomen_z"/>
    <motor name="abdomen_x" gear="100" joint="abdomen_x"/>
    <motor name="right_hip_x" gear="100" joint="right_hip_x"/>
    <motor name="right_hip_z" gear="100" joint="right_hip_z"/>
    <motor name="right_hip_y" gear="300" joint="right_hip_y"/>
    <motor name="right_knee" gear="200" joint="right_knee"/>
    <motor name="left_hip_x" gear="100" joint="left_hip_x"/>
    <motor name="left_hip_z" gear="100" joint="left_hip_z"/>
    <motor name="left_hip_y" gear="300" joint="left_hip_y"/>
    <motor name="left_knee" gear="200" joint="left_knee"/>
    <motor name="right_shoulder1" gear="25" joint="right_shoulder1"/>
    <motor name="right_shoulder2" gear="25" joint="right_shoulder2"/>
    <motor name="right_elbow" gear="25" joint="right_elbow"/>
    <motor name="left_shoulder1" gear="25" joint="left_shoulder1"/>
    <motor name="left_shoulder2" gear="25" joint="left_shoulder2"/>
    <motor name="left_elbow" gear="25" joint="left_elbow"/>
  </actuator>
</mujoco>
