<!-- The Fetch arm of gymnasium-robotics 1.4.2 assets/fetch/robot.xml, reimplemented:
     - kinematic chain, joint axes/ranges/damping/armature/stiffness and inertials copied verbatim;
     - the base keeps its three slides (damping 1e11) and rests on the floor through one
       collision box, robot0:base_link (group 3, not drawn), whose bottom face has the
       four lowest points of the original's base mesh (where MuJoCo C touches the floor).
       The base hardly moves (under 1e-6 m an episode), but the constraint solver sees
       the floor-supported base: without that support the original's grip paths end
       0.24-0.71 mm from its recording, with it 0.05 mm (experiments/model_ablation.py).
       envs/fetch/model.py puts the slides at the original's initial_qpos (BASE_QPOS0);
     - the head, e-stop, laser and fixed-torso bodies keep their inertials (the torso's
       13.3 kg and the head's 3.2 kg load the base and the torso lift) but no geoms; the
       head joints are fixed (the original without them replays its recorded runs
       unchanged); the cameras (massless) are left out;
     - the torso lift joint stays: its qpos0 (0) lies below its range, so the limit lifts
       it ~6 mm per episode in the original, and the gripper, whose mocap target is
       re-based on its own pose every step, drifts with it;
     - link meshes become boxes of the meshes' bounding boxes (visual only, group 1);
     - the finger boxes are the original's collision geoms, unchanged.
     Include in the worldbody, as the original does. -->
<mujoco>
  <body childclass="robot0:fetch" name="robot0:base_link" pos="0.2869 0.2641 0">
    <joint armature="0.0001" axis="1 0 0" damping="1e+11" name="robot0:slide0" pos="0 0 0" type="slide"/>
    <joint armature="0.0001" axis="0 1 0" damping="1e+11" name="robot0:slide1" pos="0 0 0" type="slide"/>
    <joint armature="0.0001" axis="0 0 1" damping="1e+11" name="robot0:slide2" pos="0 0 0" type="slide"/>
    <inertial diaginertia="1.2869 1.2236 0.9868" mass="70.1294" pos="-0.0036 0 0.0014" quat="0.7605 -0.0133 -0.0061 0.6491"/>
    <geom class="robot0:visual" pos="0.001863 0 0.1818" quat="0.0001979 0.6898 8.133e-05 0.724" size="0.1896 0.2642 0.2916"/>
    <geom name="robot0:base_link" group="3" pos="-0.02199 0.000535 0.05000082" size="0.188 0.123365 0.05"/>
    <body name="robot0:estop_link" pos="-0.1246 0.2389 0.3113" quat="0.7071 0.7071 0 0">
      <inertial diaginertia="0 0 0" mass="0.002" pos="0.0024 -0.0033 0.0067" quat="0.3774 -0.1814 0.1375 0.8977"/>
    </body>
    <body name="robot0:laser_link" pos="0.235 0 0.2878" quat="0 1 0 0">
      <inertial diaginertia="0 0 0" mass="0.0083" pos="-0.0306 0.0007 0.0552" quat="0.5878 0.5378 -0.4578 0.3945"/>
    </body>
    <body name="robot0:torso_fixed_link" pos="-0.0869 0 0.3774">
      <inertial diaginertia="0.3865 0.3394 0.1009" mass="13.2775" pos="-0.0722 0.0057 0.2656" quat="0.9995 0.0249 0.0177 0.011"/>
    </body>
    <body name="robot0:torso_lift_link" pos="-0.0869 0 0.3774">
      <inertial diaginertia="0.3365 0.3354 0.0943" mass="10.7796" pos="-0.0013 -0.0009 0.2935" quat="0.9993 -0.0006 0.0336 0.0185"/>
      <joint axis="0 0 1" limited="true" damping="1e+07" name="robot0:torso_lift_joint" range="0.0386 0.3861" type="slide"/>
      <geom class="robot0:visual" pos="-0.007789 0 0.315" quat="0.9997 0.0006052 0.02272 -0.0007462" size="0.1845 0.1711 0.2941"/>
      <body name="robot0:head_pan_link" pos="0.0531 0 0.603">
        <inertial diaginertia="0.0185 0.0128 0.0095" mass="2.2556" pos="0.0321 0.0161 0.039" quat="0.5148 0.5451 -0.453 0.4823"/>
        <body name="robot0:head_tilt_link" pos="0.1425 0 0.058">
          <inertial diaginertia="0.0063 0.0059 0.0014" mass="0.9087" pos="0.0081 0.0025 0.0113" quat="0.6458 0.66 -0.274 0.2689"/>
        </body>
      </body>
      <body name="robot0:shoulder_pan_link" pos="0.1195 0 0.3486">
        <inertial diaginertia="0.009 0.0086 0.0041" mass="2.5587" pos="0.0927 -0.0056 0.0564" quat="-0.1364 0.7624 -0.1562 0.613"/>
        <joint axis="0 0 1" limited="true" name="robot0:shoulder_pan_joint" range="-1.6056 1.6056"/>
        <geom class="robot0:visual" pos="0.05238 -0.01656 0.03805" quat="0.6322 0.4408 0.2871 0.5688" size="0.05716 0.07654 0.134"/>
        <body name="robot0:shoulder_lift_link" pos="0.117 0 0.06">
          <inertial diaginertia="0.0116 0.0112 0.0023" mass="2.6615" pos="0.1432 0.0072 -0.0001" quat="0.4382 0.4382 0.555 0.555"/>
          <joint axis="0 1 0" limited="true" name="robot0:shoulder_lift_joint" range="-1.221 1.518"/>
          <geom class="robot0:visual_blue" pos="0.05845 0.01726 0" quat="0.5476 0.5476 0.4473 0.4473" size="0.05621 0.05967 0.1242"/>
          <body name="robot0:upperarm_roll_link" pos="0.219 0 0">
            <inertial diaginertia="0.0047 0.0045 0.0019" mass="2.3311" pos="0.1165 0.0014 0" quat="-0.0136 0.707 0.0136 0.707"/>
            <joint axis="1 0 0" limited="false" name="robot0:upperarm_roll_joint"/>
            <geom class="robot0:visual" pos="0.06561 -0.01755 0" quat="0.5466 0.5466 0.4486 0.4486" size="0.05593 0.052 0.125"/>
            <body name="robot0:elbow_flex_link" pos="0.133 0 0">
              <inertial diaginertia="0.0086 0.0084 0.002" mass="2.1299" pos="0.1279 0.0073 0" quat="0.4332 0.4332 0.5589 0.5589"/>
              <joint axis="0 1 0" limited="true" name="robot0:elbow_flex_joint" range="-2.251 2.251"/>
              <geom class="robot0:visual_blue" pos="0.06003 0.01774 0" quat="0.5538 0.5538 0.4397 0.4397" size="0.05684 0.052 0.1182"/>
              <body name="robot0:forearm_roll_link" pos="0.197 0 0">
                <inertial diaginertia="0.0035 0.0031 0.0015" mass="1.6563" pos="0.1097 -0.0266 0" quat="-0.0715 0.7035 0.0715 0.7035"/>
                <joint armature="2.7538" axis="1 0 0" damping="3.5247" frictionloss="0" limited="false" name="robot0:forearm_roll_joint" stiffness="10"/>
                <geom class="robot0:visual" pos="0.06085 -0.03537 0" quat="0.598 0.598 0.3774 0.3774" size="0.05496 0.052 0.1214"/>
                <body name="robot0:wrist_flex_link" pos="0.1245 0 0">
                  <inertial diaginertia="0.0042 0.0042 0.0018" mass="1.725" pos="0.0882 0.0009 -0.0001" quat="0.4895 0.4895 0.5103 0.5103"/>
                  <joint axis="0 1 0" limited="true" name="robot0:wrist_flex_joint" range="-2.16 2.16"/>
                  <geom class="robot0:visual_blue" pos="0.03242 0.003612 0" quat="0.02901 0.7065 -0.02885 0.7065" size="0.052 0.06415 0.08804"/>
                  <body name="robot0:wrist_roll_link" pos="0.1385 0 0">
                    <inertial diaginertia="0.0001 0.0001 0.0001" mass="0.1354" pos="0.0095 0.0004 -0.0002"/>
                    <joint axis="1 0 0" limited="false" name="robot0:wrist_roll_joint"/>
                    <geom class="robot0:visual" pos="-0.00175 0 0" size="0.02125 0.05195 0.05196"/>
                    <body name="robot0:gripper_link" pos="0.1664 0 0">
                      <inertial diaginertia="0.0024 0.0019 0.0013" mass="1.5175" pos="-0.09 -0.0001 -0.0017" quat="0 0.7071 0 0.7071"/>
                      <geom name="robot0:gripper_link" class="robot0:visual" pos="-0.09303 0 0.001264" quat="0.4929 0.4932 -0.5067 0.507" size="0.03983 0.061 0.06306"/>
                      <body childclass="robot0:fetchGripper" name="robot0:r_gripper_finger_link" pos="0 0.0159 0">
                        <inertial diaginertia="0.1 0.1 0.1" mass="4" pos="-0.01 0 0"/>
                        <joint axis="0 1 0" name="robot0:r_gripper_finger_joint" range="0 0.05"/>
                        <geom pos="0 -0.008 0" size="0.0385 0.007 0.0135" name="robot0:r_gripper_finger_link" material="robot0:gripper_finger_mat" friction="1 0.05 0.01"/>
                      </body>
                      <body childclass="robot0:fetchGripper" name="robot0:l_gripper_finger_link" pos="0 -0.0159 0">
                        <inertial diaginertia="0.1 0.1 0.1" mass="4" pos="-0.01 0 0"/>
                        <joint axis="0 -1 0" name="robot0:l_gripper_finger_joint" range="0 0.05"/>
                        <geom pos="0 0.008 0" size="0.0385 0.007 0.0135" name="robot0:l_gripper_finger_link" material="robot0:gripper_finger_mat" friction="1 0.05 0.01"/>
                      </body>
                      <site name="robot0:grip" pos="0.02 0 0" rgba="0 0 0 0" size="0.02 0.02 0.02"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </body>
</mujoco>
