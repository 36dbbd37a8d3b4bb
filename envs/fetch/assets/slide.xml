<!-- FetchSlide (gymnasium-robotics 1.4.2 assets/fetch/slide.xml), primitive collisions.
     MJX has no cylinder-box collision, so the puck (radius 0.025, half-height 0.02 in the
     original) is a convex prism mesh that envs.fetch.model builds in code and puts in
     place of the "object0" geom below; mesh pairs take no margin in MJX. -->
<mujoco model="FetchSlide">
  <compiler angle="radian" coordinate="local"/>
  <option timestep="0.002">
    <!-- nativeccd disabled: MJX-Warp collides box-box pairs (the fingers' and, on the cylinder puck, the box
         inside it with the table) with its primitive collider, each on up to 8 contacts (it ignores the flag
         otherwise), and MuJoCo C takes libccd for convex pairs. The cylinder puck's contacts on MuJoCo C and
         MJX-Warp are set by envs.fetch.model.puck_contacts: native, one contact per convex pair, as the
         original's MuJoCo (3.11) meets a finger edge striking the puck (docs/FIDELITY.md, "The Slide strike"). -->
    <flag warmstart="enable" nativeccd="disable"/>
  </option>
  <include file="shared.xml"/>
  <worldbody>
    <geom name="floor0" pos="1 0.75 0" size="1.05 0.7 1" type="plane" condim="3" material="floor_mat"/>
    <body name="floor0" pos="1 0.75 0">
      <site name="target0" pos="0 0 0.5" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"/>
    </body>
    <body mocap="true" name="robot0:mocap" pos="0 0 0"/>
    <include file="robot.xml"/>
    <body name="table0" pos="1.32441906 0.75018422 0.2">
      <geom size="0.625 0.45 0.2" type="box" condim="3" name="table0" material="table_mat" mass="2000" friction="0.1 0.005 0.0001"/>
    </body>
    <body name="object0" pos="0.025 0.025 0.02">
      <joint name="object0:joint" type="free" damping="0.01"/>
      <geom size="0.025 0.02" type="cylinder" condim="3" name="object0" material="puck_mat" friction="0.1 0.005 0.0001" mass="2"/>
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
    <pair geom1="object0" geom2="table0" friction="0.1 0.1 0.005 0.0001 0.0001"/>
    <pair geom1="object0" geom2="floor0"/>
  </contact>
</mujoco>
