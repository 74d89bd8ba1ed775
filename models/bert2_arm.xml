<!--
  BERT II left arm, 4 DOF (shoulder flexion, shoulder abduction, humeral rotation,
  elbow flexion), wrist held fixed. This one file is loaded by MuJoCo (emulator)
  and by pinocchio.buildModelFromMJCF (controller model); see models/README.md
  for where every number comes from. Lengths, limits and neutral pose are public
  (BERT2 description); masses, inertias, damping and armature are ASSUMED.

  Base frame ("world" here) is fixed in the shoulder: x forward, y left (outward
  for the left arm), z up. At q = 0 the arm hangs along -z.
-->
<mujoco model="bert2_left_arm">
  <compiler angle="degree" inertiafromgeom="false" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <geom type="capsule" contype="0" conaffinity="0" rgba="0.7 0.7 0.75 1"/>
    <joint type="hinge" limited="true" frictionloss="0"/>
  </default>

  <worldbody>
    <geom name="shoulder_marker" type="sphere" size="0.045" pos="0 0 0" rgba="0.3 0.3 0.35 1"/>

    <!-- Shoulder flexion: positive moves the hand forward (+x). -->
    <body name="shoulder_flexion_link" pos="0 0 0">
      <joint name="shoulder_flexion" axis="0 -1 0" range="-45 45"
             damping="1.0" armature="0.02816"/>
      <!-- gimbal / motor housing: 0.3 kg, solid sphere r = 0.04 m -->
      <inertial pos="0 0 0" mass="0.3" diaginertia="0.000192 0.000192 0.000192"/>

      <!-- Shoulder abduction: positive moves the hand outward (+y). -->
      <body name="shoulder_abduction_link" pos="0 0 0">
        <joint name="shoulder_abduction" axis="1 0 0" range="-45 45"
               damping="1.0" armature="0.02816"/>
        <inertial pos="0 0 0" mass="0.3" diaginertia="0.000192 0.000192 0.000192"/>

        <!-- Humeral rotation: about the upper-arm axis (-z of this body at q = 0). -->
        <body name="upper_arm" pos="0 0 0">
          <joint name="humeral_rotation" axis="0 0 1" range="-90 90"
                 damping="0.5" armature="0.011"/>
          <!-- 2.0 kg solid cylinder r = 0.04 m, L = 0.27325 m, COM at mid-length -->
          <inertial pos="0 0 -0.136625" mass="2.0"
                    diaginertia="0.0132442604 0.0132442604 0.0016"/>
          <geom name="upper_arm_geom" fromto="0 0 0 0 0 -0.27325" size="0.04"/>

          <!-- Elbow flexion: negative flexes the forearm forward (+x). -->
          <body name="forearm" pos="0 0 -0.27325">
            <joint name="elbow_flexion" axis="0 1 0" range="-50 50"
                   damping="0.5" armature="0.011"/>
            <!-- 1.2 kg solid cylinder r = 0.035 m, L = 0.2308 m, COM at mid-length -->
            <inertial pos="0 0 -0.1154" mass="1.2"
                      diaginertia="0.005694364 0.005694364 0.000735"/>
            <geom name="forearm_geom" fromto="0 0 0 0 0 -0.2308" size="0.035"/>

            <!-- Hand: no joint (wrist held fixed). Frame at the wrist. -->
            <body name="hand" pos="0 0 -0.2308">
              <!-- 0.4 kg solid cylinder r = 0.03 m, L = 0.09 m (the palm), COM at palm centre -->
              <inertial pos="0 0 -0.14" mass="0.4" diaginertia="0.00036 0.00036 0.00018"/>
              <geom name="wrist_geom" fromto="0 0 0 0 0 -0.095" size="0.02"/>
              <geom name="palm_geom" fromto="0 0 -0.095 0 0 -0.185" size="0.03"
                    rgba="0.85 0.75 0.65 1"/>
              <!-- Palm centre: 0.095 m (wrist to hand) + 0.045 m (half palm) below the wrist. -->
              <site name="end_effector" pos="0 0 -0.14" size="0.01" rgba="1 0 0 1"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
