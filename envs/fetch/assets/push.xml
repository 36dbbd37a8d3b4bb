<!-- FetchPush (gymnasium-robotics 1.4.2 assets/fetch/push.xml), primitive collisions. -->
<mujoco model="FetchPush">
  <compiler angle="radian" coordinate="local"/>
  <option timestep="0.002">
    <flag warmstart="enable"/>
  </option>
  <include file="shared.xml"/>
  <worldbody>
    <geom name="floor0" pos="0.8 0.75 0" size="0.85 0.70 1" type="plane" condim="3" material="floor_mat"/>
    <body name="floor0" pos="0.8 0.75 0">
      <site name="target0" pos="0 0 0.5" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"/>
    </body>
    <body mocap="true" name="robot0:mocap" pos="0 0 0"/>
    <include file="robot.xml"/>
    <body pos="1.3 0.75 0.2" name="table0">
      <geom name="table0" size="0.25 0.35 0.2" type="box" mass="2000" material="table_mat"/>
    </body>
    <body name="object0" pos="0.025 0.025 0.025">
      <joint name="object0:joint" type="free" damping="0.01"/>
      <geom size="0.025 0.025 0.025" type="box" condim="3" name="object0" material="block_mat" mass="2"/>
      <site name="object0" pos="0 0 0" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"/>
    </body>
    <light directional="true" ambient="0.2 0.2 0.2" diffuse="0.8 0.8 0.8" specular="0.3 0.3 0.3" castshadow="false" pos="0 0 4" dir="0 0 -1" name="light0"/>
  </worldbody>
  <!-- Explicit pairs carry the parameters MuJoCo would mix for the original's dynamic
       contacts: condim and friction the max of the two geoms, margin the max, solref and
       solimp the mean (solmix 1). Object-table and object-floor use the defaults. -->
  <contact>
    <pair geom1="robot0:base_link" geom2="floor0" condim="3" friction="1 1 0.005 0.0001 0.0001" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <pair geom1="robot0:r_gripper_finger_link" geom2="table0" condim="4" friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <pair geom1="robot0:l_gripper_finger_link" geom2="table0" condim="4" friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <pair geom1="robot0:r_gripper_finger_link" geom2="object0" condim="4" friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <pair geom1="robot0:l_gripper_finger_link" geom2="object0" condim="4" friction="1 1 0.05 0.01 0.01" solref="0.015 1" solimp="0.945 0.97 0.0055 0.5 2" margin="0.001"/>
    <pair geom1="object0" geom2="table0"/>
    <pair geom1="object0" geom2="floor0"/>
  </contact>
</mujoco>
