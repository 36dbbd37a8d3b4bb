<!-- Shared by every Fetch task: materials, defaults, the mocap weld.
     Reimplementation of gymnasium-robotics 1.4.2 assets/fetch/shared.xml with
     primitive geoms: every geom has contype=conaffinity=0 and the contacts that
     exist are listed as explicit <pair>s in each task file. -->
<mujoco>
  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.44 0.85 0.56" rgb2="0.46 0.87 0.58" width="32" height="32"/>
    <material name="floor_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.2 0.2 0.2 1"/>
    <material name="table_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.93 0.93 0.93 1"/>
    <material name="block_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.2 0.2 0.2 1"/>
    <material name="puck_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.2 0.2 0.2 1"/>
    <material name="robot0:geomMat" shininess="0.03" specular="0.4"/>
    <material name="robot0:gripper_finger_mat" shininess="0.03" specular="0.4" reflectance="0"/>
  </asset>

  <equality>
    <!-- eq_data as the original leaves it after reset_mocap_welds: anchor 0, relpose identity. -->
    <weld body1="robot0:mocap" body2="robot0:gripper_link" relpose="0 0 0 1 0 0 0" solimp="0.9 0.95 0.001" solref="0.02 1"/>
  </equality>

  <default>
    <geom contype="0" conaffinity="0"/>
    <default class="robot0:fetch">
      <geom margin="0.001" material="robot0:geomMat" rgba="1 1 1 1" solimp="0.99 0.99 0.01" solref="0.01 1" type="box"/>
      <joint armature="1" damping="50" frictionloss="0" stiffness="0"/>
      <default class="robot0:fetchGripper">
        <geom condim="4" margin="0.001" type="box" rgba="0.356 0.361 0.376 1.0"/>
        <joint armature="100" damping="1000" limited="true" solimplimit="0.99 0.999 0.01" solreflimit="0.01 1" type="slide"/>
      </default>
      <default class="robot0:visual">
        <geom group="1" margin="0" rgba="0.356 0.361 0.376 1.0"/>
      </default>
      <default class="robot0:visual_blue">
        <geom group="1" margin="0" rgba="0.086 0.506 0.767 1.0"/>
      </default>
    </default>
  </default>
</mujoco>
