<!--
  The benchmark scene: a table top (the z = 0 plane), the gripper, and a slot for the object,
  which sim/scene.py adds from its data entry in sim/objects.py (body "object", geom "object").
  Physics options follow the lab's model (implicitfast, Newton, elliptic cones); timestep and
  solver iterations are overwritten from the Timing parameters in sim/scene.py.
-->
<mujoco model="mjx_reflex_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" solver="Newton" cone="elliptic" impratio="10"
          iterations="8" ls_iterations="8"/>
  <!-- at least one material: MJX fails on models with none (shared/notes/mjx-field-notes.md) -->
  <asset>
    <material name="table" rgba="0.55 0.45 0.35 1"/>
    <material name="object" rgba="0.85 0.3 0.25 1"/>
  </asset>
  <include file="gripper.xml"/>
  <worldbody>
    <light pos="0.4 0 1.5" dir="0 0 -1"/>
    <!-- the table collides with the object only (contype 1 against the object's conaffinity) -->
    <!-- friction 0.3: MuJoCo takes the larger coefficient of a pair, so the table's must not exceed
         the object's table friction (ObjectSpec.friction) -->
    <geom name="table" type="plane" size="1 1 0.05" material="table" contype="1" conaffinity="0"
          friction="0.3 0.005 0.0001"/>
  </worldbody>
  <!-- fingertip contact: the contact with the object nearest each tip (a sphere touches a convex
       object at one point). netforce reduction would be nicer but MJX lacks it. -->
  <sensor>
    <contact name="l_tip_contact" geom1="l_tip" geom2="object" data="found force pos normal tangent" reduce="mindist" num="1"/>
    <contact name="r_tip_contact" geom1="r_tip" geom2="object" data="found force pos normal tangent" reduce="mindist" num="1"/>
  </sensor>
</mujoco>
