<!--
  The two-finger gripper of mjx-reflex on a Cartesian wrist.

  Every dimension of the gripper lives in this file and nowhere else: the Python side reads link
  lengths, tip radius, sensor sites and actuator gains back from the compiled model. Sources
  (docs/modelling.md, "Where the numbers come from"): the lab's public MuJoCo model of a later
  revision of the hand (saloutos/brl_gripper, via shared/notes/platform-facts.md) and the ICRA
  2023 paper.
  Frame: the palm frame is the gripper frame, x from the palm toward the fingertips, y toward the
  left finger, z up. Units: metres, kilograms, radians.
-->
<mujoco model="reflex_gripper">
  <default>
    <default class="gripper">
      <!-- contype 2 / conaffinity 0: touches only geoms whose conaffinity has bit 2 (the object) -->
      <!-- condim 4 on the tips (set there): torsional friction keeps a two-point pinch from acting
           as a hinge about the line through its contacts -->
      <geom contype="2" conaffinity="0" condim="3" friction="1.0 0.02 0.0001" rgba="0.72 0.74 0.78 1"/>
      <default class="visual">
        <geom contype="0" conaffinity="0" group="1" mass="0"/>
      </default>
      <default class="flex">
        <!-- Dynamixel XM430 reflected inertia and damping, as in the lab's model. Joint friction
             loss (0.04 N m there) is left out: it adds one constraint row per joint per step. -->
        <joint type="hinge" axis="0 0 1" range="-1.5708 1.5708" armature="0.0022" damping="0.1"/>
      </default>
      <default class="tilt">
        <joint type="hinge" axis="0 1 0" range="-1 1" armature="0.0022" damping="0.1"/>
      </default>
      <default class="slide">
        <joint type="slide" armature="0.01" damping="0"/>
      </default>
    </default>
  </default>

  <worldbody>
    <!-- The wrist: three slide joints stand in for the 7-DoF arm. The palm starts at the origin of
         its slides; sim/scene.py places the slides' origin. -->
    <body name="wrist" childclass="gripper" gravcomp="1">
      <joint name="wrist_x" class="slide" axis="1 0 0" range="-1 1"/>
      <joint name="wrist_y" class="slide" axis="0 1 0" range="-1 1"/>
      <joint name="wrist_z" class="slide" axis="0 0 1" range="-1 1"/>
      <body name="palm" gravcomp="1">
        <!-- 1.2 kg for the whole gripper with its wrist actuator (paper, Section III); the
             fingers carry 0.122 kg of it -->
        <inertial pos="0.04 0 0" mass="1.078" diaginertia="0.004 0.003 0.004"/>
        <geom name="palm_visual" class="visual" type="box" pos="0.05 0 0" size="0.05 0.075 0.035"/>
        <!-- the palm's front face, as a capsule: MJX has no (box, cylinder) collision -->
        <geom name="palm_front" type="capsule" fromto="0.1 -0.045 -0.0236 0.1 0.045 -0.0236" size="0.012" mass="0"/>
        <!-- palm time-of-flight sensor, looking along +x -->
        <site name="tof_palm" pos="0.118 0 -0.0236" size="0.004" rgba="1 0 0 1"/>

        <!-- Left finger (y > 0). Its flexion axes point down (-z) so that positive angles curl it
             toward the other finger, as for the right finger, whose axes point up. -->
        <body name="l_base" pos="0.097 0.0565 -0.0236" gravcomp="1">
          <joint name="l_tilt" class="tilt"/>
          <inertial pos="0.009 0 0" mass="0.011" diaginertia="2e-6 2e-6 2e-6"/>
          <site name="l_base" size="0.005" rgba="1 0 0 1"/>
          <body name="l_prox" pos="0.0185 0 0" gravcomp="1">
            <joint name="l_mcp" class="flex" axis="0 0 -1"/>
            <inertial pos="0.025 0 0" mass="0.011" diaginertia="1e-6 3e-6 3e-6"/>
            <geom name="l_prox" type="capsule" fromto="0 0 0 0.05 0 0" size="0.008" mass="0"/>
            <body name="l_mid" pos="0.05 0 0" gravcomp="1">
              <joint name="l_pip" class="flex" axis="0 0 -1"/>
              <inertial pos="0.02 0 0" mass="0.011" diaginertia="1e-6 2e-6 2e-6"/>
              <geom name="l_mid" type="capsule" fromto="0 0 0 0.04 0 0" size="0.008" mass="0"/>
              <body name="l_dist" pos="0.04 0 0" gravcomp="1">
                <joint name="l_dip" class="flex" axis="0 0 -1"/>
                <inertial pos="0.02 0 0" mass="0.028" diaginertia="2e-6 5e-6 5e-6"/>
                <geom name="l_dist" type="capsule" fromto="0 0 0 0.0225 0 0" size="0.008" mass="0"/>
                <geom name="l_tip" type="sphere" pos="0.0325 0 0" size="0.01" mass="0" condim="4" rgba="0.2 0.5 0.9 1"/>
                <!-- fingertip sensor frame: x forward along the distal link, y toward the palm's +y -->
                <site name="l_tip" pos="0.0325 0 0" size="0.003"/>
              </body>
            </body>
          </body>
        </body>

        <!-- Right finger (y < 0), the mirror image. -->
        <body name="r_base" pos="0.097 -0.0565 -0.0236" gravcomp="1">
          <joint name="r_tilt" class="tilt"/>
          <inertial pos="0.009 0 0" mass="0.011" diaginertia="2e-6 2e-6 2e-6"/>
          <site name="r_base" size="0.005" rgba="1 0 0 1"/>
          <body name="r_prox" pos="0.0185 0 0" gravcomp="1">
            <joint name="r_mcp" class="flex" axis="0 0 1"/>
            <inertial pos="0.025 0 0" mass="0.011" diaginertia="1e-6 3e-6 3e-6"/>
            <geom name="r_prox" type="capsule" fromto="0 0 0 0.05 0 0" size="0.008" mass="0"/>
            <body name="r_mid" pos="0.05 0 0" gravcomp="1">
              <joint name="r_pip" class="flex" axis="0 0 1"/>
              <inertial pos="0.02 0 0" mass="0.011" diaginertia="1e-6 2e-6 2e-6"/>
              <geom name="r_mid" type="capsule" fromto="0 0 0 0.04 0 0" size="0.008" mass="0"/>
              <body name="r_dist" pos="0.04 0 0" gravcomp="1">
                <joint name="r_dip" class="flex" axis="0 0 1"/>
                <inertial pos="0.02 0 0" mass="0.028" diaginertia="2e-6 5e-6 5e-6"/>
                <geom name="r_dist" type="capsule" fromto="0 0 0 0.0225 0 0" size="0.008" mass="0"/>
                <geom name="r_tip" type="sphere" pos="0.0325 0 0" size="0.01" mass="0" condim="4" rgba="0.2 0.5 0.9 1"/>
                <site name="r_tip" pos="0.0325 0 0" size="0.003"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <!-- The fingertips meet each other when the hand closes on nothing or on an object pushed to one
       side: without this pair a closing hand would pass one finger through the other. -->
  <contact>
    <pair geom1="l_tip" geom2="r_tip" condim="3" friction="1 1 0.005 0.0001 0.0001"/>
  </contact>

  <!-- The paper's joint law, tau = Kp (q_des - q) + Kd (qd_des - qd) + tau_ff, inside the engine:
       force = gain * u + bias0 + bias1 q + bias2 qd with gain 1, bias = (0, -Kp, -Kd), so the
       controller sends u = Kp q_des + Kd qd_des + tau_ff (controllers read Kp, Kd back from here). -->
  <actuator>
    <general name="wrist_x" joint="wrist_x" gainprm="1" biastype="affine" biasprm="0 -3000 -150" forcelimited="true" forcerange="-200 200"/>
    <general name="wrist_y" joint="wrist_y" gainprm="1" biastype="affine" biasprm="0 -3000 -150" forcelimited="true" forcerange="-200 200"/>
    <general name="wrist_z" joint="wrist_z" gainprm="1" biastype="affine" biasprm="0 -3000 -150" forcelimited="true" forcerange="-200 200"/>
    <general name="l_tilt" joint="l_tilt" gainprm="1" biastype="affine" biasprm="0 -4 -0.02" forcelimited="true" forcerange="-1.5 1.5"/>
    <general name="l_mcp" joint="l_mcp" gainprm="1" biastype="affine" biasprm="0 -1.5 -0.01" forcelimited="true" forcerange="-1.5 1.5"/>
    <general name="l_pip" joint="l_pip" gainprm="1" biastype="affine" biasprm="0 -1.5 -0.01" forcelimited="true" forcerange="-1.5 1.5"/>
    <general name="l_dip" joint="l_dip" gainprm="1" biastype="affine" biasprm="0 -1.5 -0.01" forcelimited="true" forcerange="-1.5 1.5"/>
    <general name="r_tilt" joint="r_tilt" gainprm="1" biastype="affine" biasprm="0 -4 -0.02" forcelimited="true" forcerange="-1.5 1.5"/>
    <general name="r_mcp" joint="r_mcp" gainprm="1" biastype="affine" biasprm="0 -1.5 -0.01" forcelimited="true" forcerange="-1.5 1.5"/>
    <general name="r_pip" joint="r_pip" gainprm="1" biastype="affine" biasprm="0 -1.5 -0.01" forcelimited="true" forcerange="-1.5 1.5"/>
    <general name="r_dip" joint="r_dip" gainprm="1" biastype="affine" biasprm="0 -1.5 -0.01" forcelimited="true" forcerange="-1.5 1.5"/>
  </actuator>
</mujoco>
