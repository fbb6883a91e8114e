<!--
  Barrett BH8-282 three-finger hand on a fixed base.

  Base frame: origin at the centre of the palm's back face (wrist flange), palm faces +z
  (approach direction), palm surface at z = 0.08 m. Finger 3 (fixed) points along -y, fingers 1
  and 2 start at x = -0.025 / +0.025 m pointing along +y and spread symmetrically about the
  palm's y axis: spread 0 = both oppose finger 3, pi/2 = they oppose each other along x,
  pi = both lie beside finger 3. At zero flexion the fingers lie flat, parallel to the palm;
  flexion curls them towards +z. Dimensions after the Barrett DH parameters (Aw = 0.025,
  A1 = 0.05, A2 = 0.07, distal 0.058 incl. tip), joint ranges after the BH8-282 manual.

  Actuated DoFs (position actuators): spread, f1, f2, f3 (proximal 0 .. 2.44 rad).
  Couplings (joint equalities, q1 = c0 + c1 * q2, linear):
    f2_spread = f1_spread
    fk_distal = 0.733 + fk_proximal / 3      (42 deg offset, free-motion 1:3 ratio;
                                              the TorqueSwitch breakaway is not modelled)
  Contact pads (36): sites contact_* on the link surfaces, outward normal = site z axis:
  per finger 4 on the proximal link's inner face (every 16 mm), 4 on the distal link's inner
  face (every 13 mm) and contact_fK_tip on the distal end cap at 45 deg between the inner face
  and the link axis; a 3 x 3 grid on the palm face. Each sits exactly one capsule radius from
  the axis (on the box face for the palm), z = outward surface normal.
-->
<mujoco model="barrett_bh8_282">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <joint damping="0.1" armature="0.002"/>
    <geom contype="1" conaffinity="1" condim="4" friction="0.4 0.02 0.001" density="1200"
          rgba="0.78 0.78 0.80 1"/>
    <site type="box" size="0.007 0.007 0.0008" rgba="0.9 0.15 0.15 1" group="4"/>
    <position kp="15" forcerange="-5 5"/>
    <default class="knuckle">
      <geom type="capsule" size="0.011" rgba="0.30 0.30 0.33 1"/>
    </default>
    <default class="proximal">
      <geom type="capsule" size="0.011"/>
    </default>
    <default class="distal">
      <geom type="capsule" size="0.0105"/>
    </default>
  </default>

  <worldbody>
    <body name="palm" pos="0 0 0">
      <!-- palm: a cylinder of r 0.045, h 0.08 on the real hand; a box keeps primitives simple -->
      <geom name="palm" type="box" pos="0 0 0.04" size="0.045 0.045 0.04" density="900"
            rgba="0.30 0.30 0.33 1"/>
      <site name="contact_palm_0" pos="-0.03 -0.03 0.08" size="0.008 0.008 0.0008"/>
      <site name="contact_palm_1" pos="0 -0.03 0.08" size="0.008 0.008 0.0008"/>
      <site name="contact_palm_2" pos="0.03 -0.03 0.08" size="0.008 0.008 0.0008"/>
      <site name="contact_palm_3" pos="-0.03 0 0.08" size="0.008 0.008 0.0008"/>
      <site name="contact_palm_4" pos="0 0 0.08" size="0.008 0.008 0.0008"/>
      <site name="contact_palm_5" pos="0.03 0 0.08" size="0.008 0.008 0.0008"/>
      <site name="contact_palm_6" pos="-0.03 0.03 0.08" size="0.008 0.008 0.0008"/>
      <site name="contact_palm_7" pos="0 0.03 0.08" size="0.008 0.008 0.0008"/>
      <site name="contact_palm_8" pos="0.03 0.03 0.08" size="0.008 0.008 0.0008"/>

      <!-- finger 1: spreads about +z at x = -0.025 -->
      <body name="f1_knuckle" pos="-0.025 0 0.08">
        <joint name="f1_spread" axis="0 0 1" range="0 3.1416"/>
        <geom name="f1_knuckle" class="knuckle" fromto="0 0 0.013 0 0.05 0.013"/>
        <body name="f1_proximal" pos="0 0.05 0.013">
          <joint name="f1_proximal" axis="1 0 0" range="0 2.44"/>
          <geom name="f1_proximal" class="proximal" fromto="0 0.011 0 0 0.07 0"/>
          <site name="contact_f1_proximal_0" pos="0 0.016 0.011"/>
          <site name="contact_f1_proximal_1" pos="0 0.032 0.011"/>
          <site name="contact_f1_proximal_2" pos="0 0.048 0.011"/>
          <site name="contact_f1_proximal_3" pos="0 0.064 0.011"/>
          <body name="f1_distal" pos="0 0.07 0">
            <joint name="f1_distal" axis="1 0 0" range="0.70 1.58"/>
            <geom name="f1_distal" class="distal" fromto="0 0 0 0 0.0475 0"/>
            <site name="contact_f1_distal_0" pos="0 0.006 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f1_distal_1" pos="0 0.019 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f1_distal_2" pos="0 0.032 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f1_distal_3" pos="0 0.045 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f1_tip" pos="0 0.054924621 0.007424621" zaxis="0 1 1" size="0.004 0.004 0.0008"/>
          </body>
        </body>
      </body>

      <!-- finger 2: mirror image of finger 1, spreads about -z at x = +0.025 -->
      <body name="f2_knuckle" pos="0.025 0 0.08">
        <joint name="f2_spread" axis="0 0 -1" range="0 3.1416"/>
        <geom name="f2_knuckle" class="knuckle" fromto="0 0 0.013 0 0.05 0.013"/>
        <body name="f2_proximal" pos="0 0.05 0.013">
          <joint name="f2_proximal" axis="1 0 0" range="0 2.44"/>
          <geom name="f2_proximal" class="proximal" fromto="0 0.011 0 0 0.07 0"/>
          <site name="contact_f2_proximal_0" pos="0 0.016 0.011"/>
          <site name="contact_f2_proximal_1" pos="0 0.032 0.011"/>
          <site name="contact_f2_proximal_2" pos="0 0.048 0.011"/>
          <site name="contact_f2_proximal_3" pos="0 0.064 0.011"/>
          <body name="f2_distal" pos="0 0.07 0">
            <joint name="f2_distal" axis="1 0 0" range="0.70 1.58"/>
            <geom name="f2_distal" class="distal" fromto="0 0 0 0 0.0475 0"/>
            <site name="contact_f2_distal_0" pos="0 0.006 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f2_distal_1" pos="0 0.019 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f2_distal_2" pos="0 0.032 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f2_distal_3" pos="0 0.045 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f2_tip" pos="0 0.054924621 0.007424621" zaxis="0 1 1" size="0.004 0.004 0.0008"/>
          </body>
        </body>
      </body>

      <!-- finger 3: fixed, points along -y (frame turned by pi about z) -->
      <body name="f3_knuckle" pos="0 0 0.08" quat="0 0 0 1">
        <geom name="f3_knuckle" class="knuckle" fromto="0 0 0.013 0 0.05 0.013"/>
        <body name="f3_proximal" pos="0 0.05 0.013">
          <joint name="f3_proximal" axis="1 0 0" range="0 2.44"/>
          <geom name="f3_proximal" class="proximal" fromto="0 0.011 0 0 0.07 0"/>
          <site name="contact_f3_proximal_0" pos="0 0.016 0.011"/>
          <site name="contact_f3_proximal_1" pos="0 0.032 0.011"/>
          <site name="contact_f3_proximal_2" pos="0 0.048 0.011"/>
          <site name="contact_f3_proximal_3" pos="0 0.064 0.011"/>
          <body name="f3_distal" pos="0 0.07 0">
            <joint name="f3_distal" axis="1 0 0" range="0.70 1.58"/>
            <geom name="f3_distal" class="distal" fromto="0 0 0 0 0.0475 0"/>
            <site name="contact_f3_distal_0" pos="0 0.006 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f3_distal_1" pos="0 0.019 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f3_distal_2" pos="0 0.032 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f3_distal_3" pos="0 0.045 0.0105" size="0.005 0.005 0.0008"/>
            <site name="contact_f3_tip" pos="0 0.054924621 0.007424621" zaxis="0 1 1" size="0.004 0.004 0.0008"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint name="spread_mirror" joint1="f2_spread" joint2="f1_spread" polycoef="0 1 0 0 0"/>
    <joint name="f1_coupling" joint1="f1_distal" joint2="f1_proximal"
           polycoef="0.733 0.333333333 0 0 0"/>
    <joint name="f2_coupling" joint1="f2_distal" joint2="f2_proximal"
           polycoef="0.733 0.333333333 0 0 0"/>
    <joint name="f3_coupling" joint1="f3_distal" joint2="f3_proximal"
           polycoef="0.733 0.333333333 0 0 0"/>
  </equality>

  <actuator>
    <position name="spread" joint="f1_spread" ctrlrange="0 3.1416"/>
    <position name="f1" joint="f1_proximal" ctrlrange="0 2.44"/>
    <position name="f2" joint="f2_proximal" ctrlrange="0 2.44"/>
    <position name="f3" joint="f3_proximal" ctrlrange="0 2.44"/>
  </actuator>
</mujoco>
