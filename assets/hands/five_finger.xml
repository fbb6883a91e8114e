<!--
  Five-finger anthropomorphic hand (right hand) with Shadow Dexterous Hand dimensions and joint
  ranges, on a fixed base, collision geometry from capsules and boxes.

  Base frame: origin at the wrist end of the palm, fingers extend along +y, the palm (palmar
  side) faces +z, the thumb is on the +x side. Knuckles (MCP) at y = 0.095..0.099 m; phalanx
  lengths 0.045 / 0.025 / 0.026 m (fingers), 0.038 / 0.032 / 0.0275 m (thumb).
  Joint names follow the Shadow hand: FF, MF, RF: J4 (abduction, about +z), J3 (MCP flexion),
  J2 (PIP), J1 (DIP); LF adds J5 (metacarpal cupping); TH: J5 (roll about the thumb axis),
  J4 (lift out of the palm plane), J3, J2 (side), J1 (distal flexion). Flexion about +x curls
  the fingers towards +z (palmar side).

  Actuated DoFs (position actuators): FFJ4 FFJ3 FFJ2 MFJ4 MFJ3 MFJ2 RFJ4 RFJ3 RFJ2
  LFJ5 LFJ4 LFJ3 LFJ2 THJ5 THJ4 THJ3 THJ2 THJ1 (18). As on the Shadow hand, J1 = J2 on
  FF/MF/RF/LF (joint equalities, polycoef "0 1 0 0 0"); the wrist is the free wrist added by
  genusgrasp.hands.load_hand.
  Contact pads (41): sites contact_* on the link surfaces, outward normal = site z axis: 2 on
  the palmar face of every phalanx (at 1/4 and 3/4 of its length), contact_XX_tip on each
  distal end cap at 45 deg between the palmar face and the link axis, a 3 x 2 grid on the palm
  face. Each sits exactly one capsule radius from the axis (on the box face for the palm),
  z = outward surface normal.
-->
<mujoco model="five_finger">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>

  <default>
    <joint damping="0.05" armature="0.0005"/>
    <geom contype="1" conaffinity="1" condim="4" friction="0.5 0.02 0.001" density="1100"
          rgba="0.82 0.72 0.62 1"/>
    <site type="box" size="0.006 0.006 0.0008" rgba="0.9 0.15 0.15 1" group="4"/>
    <position kp="4" forcerange="-2 2"/>
    <default class="proximal"><geom type="capsule" size="0.01"/></default>
    <default class="middle"><geom type="capsule" size="0.009"/></default>
    <default class="distal"><geom type="capsule" size="0.008"/></default>
  </default>

  <worldbody>
    <body name="palm" pos="0 0 0">
      <geom name="palm" type="box" pos="0.0125 0.0475 0" size="0.0325 0.0475 0.0111"
            density="900" rgba="0.25 0.25 0.28 1"/>
      <site name="contact_palm_0" pos="-0.012 0.04 0.0111" size="0.007 0.007 0.0008"/>
      <site name="contact_palm_1" pos="0.006 0.04 0.0111" size="0.007 0.007 0.0008"/>
      <site name="contact_palm_2" pos="0.024 0.04 0.0111" size="0.007 0.007 0.0008"/>
      <site name="contact_palm_3" pos="-0.012 0.075 0.0111" size="0.007 0.007 0.0008"/>
      <site name="contact_palm_4" pos="0.006 0.075 0.0111" size="0.007 0.007 0.0008"/>
      <site name="contact_palm_5" pos="0.024 0.075 0.0111" size="0.007 0.007 0.0008"/>
      <body name="ff_proximal" pos="0.033 0.095 0">
        <joint name="FFJ4" axis="0 0 1" range="-0.349 0.349"/>
        <joint name="FFJ3" axis="1 0 0" range="-0.262 1.571"/>
        <geom name="ff_proximal" class="proximal" fromto="0 0 0 0 0.045 0"/>
        <site name="contact_ff_proximal_0" pos="0 0.01125 0.01"/>
        <site name="contact_ff_proximal_1" pos="0 0.03375 0.01"/>
        <body name="ff_middle" pos="0 0.045 0">
          <joint name="FFJ2" axis="1 0 0" range="0 1.571"/>
          <geom name="ff_middle" class="middle" fromto="0 0 0 0 0.025 0"/>
          <site name="contact_ff_middle_0" pos="0 0.00625 0.009" size="0.005 0.005 0.0008"/>
          <site name="contact_ff_middle_1" pos="0 0.01875 0.009" size="0.005 0.005 0.0008"/>
          <body name="ff_distal" pos="0 0.025 0">
            <joint name="FFJ1" axis="1 0 0" range="0 1.571"/>
            <geom name="ff_distal" class="distal" fromto="0 0 0 0 0.018 0"/>
            <site name="contact_ff_distal_0" pos="0 0.0045 0.008" size="0.004 0.004 0.0008"/>
            <site name="contact_ff_distal_1" pos="0 0.0135 0.008" size="0.004 0.004 0.0008"/>
            <site name="contact_ff_tip" pos="0 0.023656854 0.005656854" zaxis="0 1 1" size="0.004 0.004 0.0008"/>
          </body>
        </body>
      </body>
      <body name="mf_proximal" pos="0.011 0.099 0">
        <joint name="MFJ4" axis="0 0 1" range="-0.349 0.349"/>
        <joint name="MFJ3" axis="1 0 0" range="-0.262 1.571"/>
        <geom name="mf_proximal" class="proximal" fromto="0 0 0 0 0.045 0"/>
        <site name="contact_mf_proximal_0" pos="0 0.01125 0.01"/>
        <site name="contact_mf_proximal_1" pos="0 0.03375 0.01"/>
        <body name="mf_middle" pos="0 0.045 0">
          <joint name="MFJ2" axis="1 0 0" range="0 1.571"/>
          <geom name="mf_middle" class="middle" fromto="0 0 0 0 0.025 0"/>
          <site name="contact_mf_middle_0" pos="0 0.00625 0.009" size="0.005 0.005 0.0008"/>
          <site name="contact_mf_middle_1" pos="0 0.01875 0.009" size="0.005 0.005 0.0008"/>
          <body name="mf_distal" pos="0 0.025 0">
            <joint name="MFJ1" axis="1 0 0" range="0 1.571"/>
            <geom name="mf_distal" class="distal" fromto="0 0 0 0 0.018 0"/>
            <site name="contact_mf_distal_0" pos="0 0.0045 0.008" size="0.004 0.004 0.0008"/>
            <site name="contact_mf_distal_1" pos="0 0.0135 0.008" size="0.004 0.004 0.0008"/>
            <site name="contact_mf_tip" pos="0 0.023656854 0.005656854" zaxis="0 1 1" size="0.004 0.004 0.0008"/>
          </body>
        </body>
      </body>
      <body name="rf_proximal" pos="-0.011 0.095 0">
        <joint name="RFJ4" axis="0 0 1" range="-0.349 0.349"/>
        <joint name="RFJ3" axis="1 0 0" range="-0.262 1.571"/>
        <geom name="rf_proximal" class="proximal" fromto="0 0 0 0 0.045 0"/>
        <site name="contact_rf_proximal_0" pos="0 0.01125 0.01"/>
        <site name="contact_rf_proximal_1" pos="0 0.03375 0.01"/>
        <body name="rf_middle" pos="0 0.045 0">
          <joint name="RFJ2" axis="1 0 0" range="0 1.571"/>
          <geom name="rf_middle" class="middle" fromto="0 0 0 0 0.025 0"/>
          <site name="contact_rf_middle_0" pos="0 0.00625 0.009" size="0.005 0.005 0.0008"/>
          <site name="contact_rf_middle_1" pos="0 0.01875 0.009" size="0.005 0.005 0.0008"/>
          <body name="rf_distal" pos="0 0.025 0">
            <joint name="RFJ1" axis="1 0 0" range="0 1.571"/>
            <geom name="rf_distal" class="distal" fromto="0 0 0 0 0.018 0"/>
            <site name="contact_rf_distal_0" pos="0 0.0045 0.008" size="0.004 0.004 0.0008"/>
            <site name="contact_rf_distal_1" pos="0 0.0135 0.008" size="0.004 0.004 0.0008"/>
            <site name="contact_rf_tip" pos="0 0.023656854 0.005656854" zaxis="0 1 1" size="0.004 0.004 0.0008"/>
          </body>
        </body>
      </body>
      <body name="lf_metacarpal" pos="-0.033 0.0207 0">
        <joint name="LFJ5" axis="0.5736 0.8192 0" range="0 0.785"/>
        <geom name="lf_metacarpal" type="box" pos="0 0.0172 0" size="0.011 0.0379 0.0111"
              density="900" rgba="0.25 0.25 0.28 1"/>
        <body name="lf_proximal" pos="0 0.0658 0">
          <joint name="LFJ4" axis="0 0 1" range="-0.349 0.349"/>
          <joint name="LFJ3" axis="1 0 0" range="-0.262 1.571"/>
          <geom name="lf_proximal" class="proximal" fromto="0 0 0 0 0.045 0"/>
          <site name="contact_lf_proximal_0" pos="0 0.01125 0.01"/>
          <site name="contact_lf_proximal_1" pos="0 0.03375 0.01"/>
          <body name="lf_middle" pos="0 0.045 0">
            <joint name="LFJ2" axis="1 0 0" range="0 1.571"/>
            <geom name="lf_middle" class="middle" fromto="0 0 0 0 0.025 0"/>
            <site name="contact_lf_middle_0" pos="0 0.00625 0.009" size="0.005 0.005 0.0008"/>
            <site name="contact_lf_middle_1" pos="0 0.01875 0.009" size="0.005 0.005 0.0008"/>
            <body name="lf_distal" pos="0 0.025 0">
              <joint name="LFJ1" axis="1 0 0" range="0 1.571"/>
              <geom name="lf_distal" class="distal" fromto="0 0 0 0 0.018 0"/>
              <site name="contact_lf_distal_0" pos="0 0.0045 0.008" size="0.004 0.004 0.0008"/>
              <site name="contact_lf_distal_1" pos="0 0.0135 0.008" size="0.004 0.004 0.0008"/>
              <site name="contact_lf_tip" pos="0 0.023656854 0.005656854" zaxis="0 1 1" size="0.004 0.004 0.0008"/>
            </body>
          </body>
        </body>
      </body>
      <!-- thumb: local y along the thumb, local z (pad side) faces the index finger -->
      <body name="th_proximal" pos="0.034 0.029 0.0085" xyaxes="0 0 1 0.7071 0.7071 0">
        <joint name="THJ5" axis="0 1 0" range="-1.047 1.047"/>
        <joint name="THJ4" axis="0 0 -1" range="0 1.222"/>
        <geom name="th_proximal" type="capsule" size="0.012" fromto="0 0 0 0 0.038 0"/>
        <site name="contact_th_proximal_0" pos="0 0.0095 0.012"/>
        <site name="contact_th_proximal_1" pos="0 0.0285 0.012"/>
        <body name="th_middle" pos="0 0.038 0">
          <joint name="THJ3" axis="1 0 0" range="-0.209 0.209"/>
          <joint name="THJ2" axis="0 0 -1" range="-0.698 0.698"/>
          <geom name="th_middle" type="capsule" size="0.011" fromto="0 0 0 0 0.032 0"/>
          <site name="contact_th_middle_0" pos="0 0.008 0.011" size="0.005 0.005 0.0008"/>
          <site name="contact_th_middle_1" pos="0 0.024 0.011" size="0.005 0.005 0.0008"/>
          <body name="th_distal" pos="0 0.032 0">
            <joint name="THJ1" axis="1 0 0" range="-0.262 1.571"/>
            <geom name="th_distal" type="capsule" size="0.01" fromto="0 0 0 0 0.0175 0"/>
            <site name="contact_th_distal_0" pos="0 0.0044 0.01" size="0.004 0.004 0.0008"/>
            <site name="contact_th_distal_1" pos="0 0.0131 0.01" size="0.004 0.004 0.0008"/>
            <site name="contact_th_tip" pos="0 0.024571068 0.007071068" zaxis="0 1 1" size="0.004 0.004 0.0008"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <joint name="ff_coupling" joint1="FFJ1" joint2="FFJ2" polycoef="0 1 0 0 0"/>
    <joint name="mf_coupling" joint1="MFJ1" joint2="MFJ2" polycoef="0 1 0 0 0"/>
    <joint name="rf_coupling" joint1="RFJ1" joint2="RFJ2" polycoef="0 1 0 0 0"/>
    <joint name="lf_coupling" joint1="LFJ1" joint2="LFJ2" polycoef="0 1 0 0 0"/>
  </equality>

  <actuator>
    <position name="FFJ4" joint="FFJ4" ctrlrange="-0.349 0.349"/>
    <position name="FFJ3" joint="FFJ3" ctrlrange="-0.262 1.571"/>
    <position name="FFJ2" joint="FFJ2" ctrlrange="0 1.571"/>
    <position name="MFJ4" joint="MFJ4" ctrlrange="-0.349 0.349"/>
    <position name="MFJ3" joint="MFJ3" ctrlrange="-0.262 1.571"/>
    <position name="MFJ2" joint="MFJ2" ctrlrange="0 1.571"/>
    <position name="RFJ4" joint="RFJ4" ctrlrange="-0.349 0.349"/>
    <position name="RFJ3" joint="RFJ3" ctrlrange="-0.262 1.571"/>
    <position name="RFJ2" joint="RFJ2" ctrlrange="0 1.571"/>
    <position name="LFJ5" joint="LFJ5" ctrlrange="0 0.785"/>
    <position name="LFJ4" joint="LFJ4" ctrlrange="-0.349 0.349"/>
    <position name="LFJ3" joint="LFJ3" ctrlrange="-0.262 1.571"/>
    <position name="LFJ2" joint="LFJ2" ctrlrange="0 1.571"/>
    <position name="THJ5" joint="THJ5" ctrlrange="-1.047 1.047"/>
    <position name="THJ4" joint="THJ4" ctrlrange="0 1.222"/>
    <position name="THJ3" joint="THJ3" ctrlrange="-0.209 0.209"/>
    <position name="THJ2" joint="THJ2" ctrlrange="-0.698 0.698"/>
    <position name="THJ1" joint="THJ1" ctrlrange="-0.262 1.571"/>
  </actuator>
</mujoco>
