<!-- diverjax platform diver: 7 bodies, free base + 10 hinges, de Leva 70 kg / 1.75 m male.
     Generated from diverjax/joints.py (axes, armature); inertials from the project reference.
     x = diver's right, y = anterior, z = up; segments hang along -z. Contact off, no MuJoCo
     joint limits (ranges are enforced by the JAX torque law). Water surface at z = 0,
     platform at z = 10. -->
<mujoco model="diver">
  <compiler angle="radian" inertiafromgeom="false" autolimits="false"/>
  <option timestep="0.002" integrator="RK4" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <visual><global offwidth="960" offheight="720"/></visual>
  <asset>
    <material name="skin" rgba="0.85 0.66 0.53 1"/>
    <material name="suit" rgba="0.15 0.3 0.7 1"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.4 0.6" rgb2="0.25 0.45 0.65" width="64" height="64"/>
    <material name="water" texture="grid" texrepeat="8 8" rgba="0.3 0.5 0.8 0.6"/>
  </asset>
  <worldbody>
    <light pos="0 -6 16" dir="0 0.4 -1" directional="true"/>
    <geom name="water" type="plane" size="12 12 0.1" pos="0 0 0" material="water" contype="0" conaffinity="0"/>
    <geom name="platform" type="box" size="1.0 2.5 0.1" pos="0 -3.0 9.9" rgba="0.7 0.7 0.7 1" contype="0" conaffinity="0"/>
    <body name="trunk" pos="0 0 11">
      <freejoint name="root"/>
      <inertial pos="0 0 0.355" mass="35.28" diaginertia="1.864 2.018 0.339"/>
      <geom name="trunk" type="capsule" fromto="0 0 0.05 0 0 0.55" size="0.14" material="suit"/>
      <geom name="head" type="sphere" pos="0 0 0.74" size="0.105" material="skin"/>
      <site name="head_top" pos="0 0 0.851" size="0.01"/>
      <body name="r_upper_arm" pos="0.21 0 0.6064">
        <joint name="r_shoulder_abd" type="hinge" axis="0 -1 0" limited="false" armature="0.05" damping="0"/>
        <joint name="r_shoulder_flex" type="hinge" axis="1 0 0" limited="false" armature="0.05" damping="0"/>
        <joint name="r_shoulder_rot" type="hinge" axis="0 0 1" limited="false" armature="0.05" damping="0"/>
        <inertial pos="0 0 -0.163" mass="1.897" diaginertia="0.0110 0.0124 0.0038"/>
        <geom name="r_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.283" size="0.045" material="skin"/>
        <site name="r_elbow" pos="0 0 -0.283" size="0.01"/>
        <body name="r_forearm" pos="0 0 -0.283">
          <joint name="r_elbow" type="hinge" axis="1 0 0" limited="false" armature="0.01" damping="0"/>
          <inertial pos="0 0 -0.1825" mass="1.561" diaginertia="0.0210 0.0219 0.0017"/>
          <geom name="r_forearm" type="capsule" fromto="0 0 0 0 0 -0.357" size="0.035" material="skin"/>
          <site name="r_hand" pos="0 0 -0.357" size="0.01"/>
        </body>
      </body>
      <body name="l_upper_arm" pos="-0.21 0 0.6064">
        <joint name="l_shoulder_abd" type="hinge" axis="0 1 0" limited="false" armature="0.05" damping="0"/>
        <joint name="l_shoulder_flex" type="hinge" axis="1 0 0" limited="false" armature="0.05" damping="0"/>
        <joint name="l_shoulder_rot" type="hinge" axis="0 0 -1" limited="false" armature="0.05" damping="0"/>
        <inertial pos="0 0 -0.163" mass="1.897" diaginertia="0.0110 0.0124 0.0038"/>
        <geom name="l_upper_arm" type="capsule" fromto="0 0 0 0 0 -0.283" size="0.045" material="skin"/>
        <site name="l_elbow" pos="0 0 -0.283" size="0.01"/>
        <body name="l_forearm" pos="0 0 -0.283">
          <joint name="l_elbow" type="hinge" axis="1 0 0" limited="false" armature="0.01" damping="0"/>
          <inertial pos="0 0 -0.1825" mass="1.561" diaginertia="0.0210 0.0219 0.0017"/>
          <geom name="l_forearm" type="capsule" fromto="0 0 0 0 0 -0.357" size="0.035" material="skin"/>
          <site name="l_hand" pos="0 0 -0.357" size="0.01"/>
        </body>
      </body>
      <body name="r_leg" pos="0.081 0 0">
        <joint name="r_hip" type="hinge" axis="1 0 0" limited="false" armature="0" damping="0"/>
        <inertial pos="0 0 -0.326" mass="13.902" diaginertia="1.127 1.129 0.047"/>
        <geom name="r_thigh" type="capsule" fromto="0 0 0 0 0 -0.424" size="0.075" material="suit"/>
        <geom name="r_shank" type="capsule" fromto="0 0 -0.424 0 0 -1.07" size="0.05" material="skin"/>
        <site name="r_toe" pos="0 0 -1.120" size="0.01"/>
      </body>
      <body name="l_leg" pos="-0.081 0 0">
        <joint name="l_hip" type="hinge" axis="1 0 0" limited="false" armature="0" damping="0"/>
        <inertial pos="0 0 -0.326" mass="13.902" diaginertia="1.127 1.129 0.047"/>
        <geom name="l_thigh" type="capsule" fromto="0 0 0 0 0 -0.424" size="0.075" material="suit"/>
        <geom name="l_shank" type="capsule" fromto="0 0 -0.424 0 0 -1.07" size="0.05" material="skin"/>
        <site name="l_toe" pos="0 0 -1.120" size="0.01"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="r_shoulder_abd" joint="r_shoulder_abd" gear="1" ctrllimited="false"/>
    <motor name="r_shoulder_flex" joint="r_shoulder_flex" gear="1" ctrllimited="false"/>
    <motor name="r_shoulder_rot" joint="r_shoulder_rot" gear="1" ctrllimited="false"/>
    <motor name="r_elbow" joint="r_elbow" gear="1" ctrllimited="false"/>
    <motor name="l_shoulder_abd" joint="l_shoulder_abd" gear="1" ctrllimited="false"/>
    <motor name="l_shoulder_flex" joint="l_shoulder_flex" gear="1" ctrllimited="false"/>
    <motor name="l_shoulder_rot" joint="l_shoulder_rot" gear="1" ctrllimited="false"/>
    <motor name="l_elbow" joint="l_elbow" gear="1" ctrllimited="false"/>
    <motor name="r_hip" joint="r_hip" gear="1" ctrllimited="false"/>
    <motor name="l_hip" joint="l_hip" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
