<!--
  Example hand: a two-finger gripper, the smallest hand that follows the genusgrasp hand
  convention (see README.md in this folder). Copy it to start a new hand.

  Base frame: palm faces +z, the two fingers stand on the palm at x = -0.03 / +0.03 m and
  extend along +z; closing turns each finger towards the other (about +y / -y).
  Actuated DoFs: left, right (proximal joints). Each distal joint is coupled to its proximal
  joint: distal = 0.5 * proximal (joint equality, polycoef "0 0.5 0 0 0").
  Pads: contact_palm plus one on the inner face of every link (5 in all).
-->
<mujoco model="example_gripper">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <default>
    <joint damping="0.05" armature="0.001"/>
    <geom contype="1" conaffinity="1" condim="4" friction="0.5 0.02 0.001" density="1000"
          rgba="0.6 0.65 0.75 1"/>
    <site type="box" size="0.006 0.006 0.0008" rgba="0.9 0.15 0.15 1" group="4"/>
    <position kp="10" forcerange="-5 5"/>
    <default class="link"><geom type="capsule" size="0.008"/></default>
  </default>
  <worldbody>
    <body name="palm">
      <geom name="palm" type="box" pos="0 0 0.02" size="0.045 0.02 0.02" rgba="0.3 0.3 0.35 1"/>
      <site name="contact_palm" pos="0 0 0.04" size="0.012 0.012 0.0008"/>
      <body name="left_proximal" pos="-0.03 0 0.05">
        <joint name="left_proximal" axis="0 1 0" range="-0.3 1.2"/>
        <geom name="left_proximal" class="link" fromto="0 0 0 0 0 0.05"/>
        <site name="contact_left_proximal" pos="0.008 0 0.028" zaxis="1 0 0"/>
        <body name="left_distal" pos="0 0 0.05">
          <joint name="left_distal" axis="0 1 0" range="-0.15 0.6"/>
          <geom name="left_distal" class="link" fromto="0 0 0 0 0 0.04"/>
          <site name="contact_left_distal" pos="0.008 0 0.025" zaxis="1 0 0"/>
        </body>
      </body>
      <body name="right_proximal" pos="0.03 0 0.05">
        <joint name="right_proximal" axis="0 -1 0" range="-0.3 1.2"/>
        <geom name="right_proximal" class="link" fromto="0 0 0 0 0 0.05"/>
        <site name="contact_right_proximal" pos="-0.008 0 0.028" zaxis="-1 0 0"/>
        <body name="right_distal" pos="0 0 0.05">
          <joint name="right_distal" axis="0 -1 0" range="-0.15 0.6"/>
          <geom name="right_distal" class="link" fromto="0 0 0 0 0 0.04"/>
          <site name="contact_right_distal" pos="-0.008 0 0.025" zaxis="-1 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
  <equality>
    <joint joint1="left_distal" joint2="left_proximal" polycoef="0 0.5 0 0 0"/>
    <joint joint1="right_distal" joint2="right_proximal" polycoef="0 0.5 0 0 0"/>
  </equality>
  <actuator>
    <position name="left" joint="left_proximal" ctrlrange="-0.3 1.2"/>
    <position name="right" joint="right_proximal" ctrlrange="-0.3 1.2"/>
  </actuator>
</mujoco>
