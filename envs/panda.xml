<!--
  Franka Emika Panda, primitive geoms only (no meshes, nothing downloaded).

  Kinematics follow Franka's published (Craig / modified) DH table
      a     = [0, 0, 0, 0.0825, -0.0825, 0, 0.088]
      d     = [0.333, 0, 0.316, 0, 0.384, 0, 0]
      alpha = [0, -pi/2, pi/2, pi/2, -pi/2, pi/2, pi/2]
  plus the flange 0.107 m along z of link 7. Body frames coincide with the DH frames
  (every joint rotates about its local z axis); quat="1 -1 0 0" is -pi/2 about x,
  quat="1 1 0 0" is +pi/2 about x (MuJoCo normalises the quaternions).
  Joint ranges are the datasheet values; masses, centres of mass and inertias are the
  identified values also used by MuJoCo Menagerie (franka_emika_panda/panda.xml).
  Actuators are joint position servos (biastype affine), gains as in Menagerie.

  Collision: every arm geom has contype=0 conaffinity=0, so the arm collides with nothing.
  No fingers: a rigid "hand" body sits at the flange (rotated -pi/4 about z as the real
  Franka hand); envs/scene.py attaches the pitcher to it.
-->
<mujoco model="panda">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="panda">
      <joint armature="0.1" damping="1" axis="0 0 1" range="-2.8973 2.8973"/>
      <general dyntype="none" biastype="affine" ctrlrange="-2.8973 2.8973" forcerange="-87 87"/>
      <geom contype="0" conaffinity="0" group="2" density="0" rgba="0.95 0.95 0.95 1"/>
      <default class="panda_dark">
        <geom rgba="0.25 0.25 0.25 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="link0" childclass="panda">
      <inertial mass="0.629769" pos="-0.041018 -0.00014 0.049974"
          fullinertia="0.00315 0.00388 0.004285 8.2904e-7 0.00015 8.2299e-6"/>
      <geom name="link0_base" type="cylinder" size="0.09 0.02" pos="-0.04 0 0.02" class="panda_dark"/>
      <geom name="link0_body" type="capsule" size="0.06" fromto="-0.05 0 0.03 0 0 0.14"/>

      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
            fullinertia="0.70337 0.70661 0.0091170 -0.00013900 0.0067720 0.019169"/>
        <joint name="joint1"/>
        <geom name="link1_body" type="capsule" size="0.06" fromto="0 0 -0.19 0 0 -0.06"/>
        <geom name="link1_joint2" type="cylinder" size="0.06 0.06" quat="1 1 0 0"/>

        <body name="link2" quat="1 -1 0 0">
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
              fullinertia="0.0079620 2.8110e-2 2.5995e-2 -3.925e-3 1.0254e-2 7.04e-4"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_body" type="capsule" size="0.06" fromto="0 -0.06 0 0 -0.2 0"/>

          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0">
            <inertial mass="3.228604" pos="2.7518e-2 3.9252e-2 -6.6502e-2"
                fullinertia="3.7242e-2 3.6155e-2 1.083e-2 -4.761e-3 -1.1396e-2 -1.2805e-2"/>
            <joint name="joint3"/>
            <geom name="link3_body" type="capsule" size="0.06" fromto="0 0 -0.14 0 0 -0.02"/>
            <geom name="link3_elbow" type="capsule" size="0.055" fromto="0 0 0 0.0825 0 0"/>
            <geom name="link3_joint4" type="cylinder" size="0.055 0.055" pos="0.0825 0 0"
                quat="1 1 0 0" class="panda_dark"/>

            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0">
              <inertial mass="3.587895" pos="-5.317e-2 1.04419e-1 2.7454e-2"
                  fullinertia="2.5853e-2 1.9552e-2 2.8323e-2 7.796e-3 -1.332e-3 8.641e-3"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_elbow" type="capsule" size="0.055" fromto="0 0 0.02 -0.0825 0.07 0.02"/>

              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0">
                <inertial mass="1.225946" pos="-1.1953e-2 4.1065e-2 -3.8437e-2"
                    fullinertia="3.5549e-2 2.9474e-2 8.627e-3 -2.117e-3 -4.037e-3 2.29e-4"/>
                <joint name="joint5"/>
                <geom name="link5_forearm" type="capsule" size="0.05" fromto="0 0 -0.3 0 0 -0.06"/>
                <geom name="link5_wrist" type="capsule" size="0.04" fromto="0 0.08 -0.1 0 0.08 -0.02"/>
                <geom name="link5_joint6" type="cylinder" size="0.05 0.06" quat="1 1 0 0" class="panda_dark"/>

                <body name="link6" quat="1 1 0 0">
                  <inertial mass="1.666555" pos="6.0149e-2 -1.4117e-2 -1.0517e-2"
                      fullinertia="1.964e-3 4.354e-3 5.433e-3 1.09e-4 -1.158e-3 3.41e-4"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_body" type="capsule" size="0.045" fromto="0 0 -0.02 0.088 0 -0.02"/>

                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0">
                    <inertial mass="7.35522e-01" pos="1.0517e-2 -4.252e-3 6.1597e-2"
                        fullinertia="1.2516e-2 1.0027e-2 4.815e-3 -4.28e-4 -1.196e-3 -7.41e-4"/>
                    <joint name="joint7"/>
                    <geom name="link7_body" type="cylinder" size="0.045 0.04" pos="0 0 0.06"
                        class="panda_dark"/>
                    <geom name="link7_flange" type="cylinder" size="0.032 0.0035" pos="0 0 0.1035"/>
                    <site name="flange" pos="0 0 0.107" size="0.005" group="3"/>

                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834">
                      <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
                      <geom name="hand_body" type="box" size="0.03 0.1 0.03" pos="0 0 0.03"/>
                      <geom name="hand_finger_left" type="box" size="0.01 0.009 0.025"
                          pos="0 0.03 0.0834" class="panda_dark"/>
                      <geom name="hand_finger_right" type="box" size="0.01 0.009 0.025"
                          pos="0 -0.03 0.0834" class="panda_dark"/>
                      <site name="tcp" pos="0 0 0.1034" size="0.005" group="3"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general class="panda" name="actuator1" joint="joint1" gainprm="4500" biasprm="0 -4500 -450"/>
    <general class="panda" name="actuator2" joint="joint2" gainprm="4500" biasprm="0 -4500 -450"
        ctrlrange="-1.7628 1.7628"/>
    <general class="panda" name="actuator3" joint="joint3" gainprm="3500" biasprm="0 -3500 -350"/>
    <general class="panda" name="actuator4" joint="joint4" gainprm="3500" biasprm="0 -3500 -350"
        ctrlrange="-3.0718 -0.0698"/>
    <general class="panda" name="actuator5" joint="joint5" gainprm="2000" biasprm="0 -2000 -200"
        forcerange="-12 12"/>
    <general class="panda" name="actuator6" joint="joint6" gainprm="2000" biasprm="0 -2000 -200"
        forcerange="-12 12" ctrlrange="-0.0175 3.7525"/>
    <general class="panda" name="actuator7" joint="joint7" gainprm="2000" biasprm="0 -2000 -200"
        forcerange="-12 12"/>
  </actuator>
</mujoco>
