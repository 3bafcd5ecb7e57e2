<?xml version="1.0"?>
<!-- The 5-DoF writing arm (HEBI A-2085-05 chain, from the public hebi_description kit as
     summarised in docs/robot.md): X8-9, X8-16, X8-9, X5-1, X5-1 actuators, two 0.325 m tube
     links, two brackets and a pen holder. Every joint turns about its local z axis; each
     joint origin folds the bracket or link transform and the actuator's output height
     together. Masses: actuators 0.48 / 0.34 kg, tube links 0.4 (l + 0.03) + 0.26 kg,
     brackets 0.215 / 0.1 kg. The pen tip is the kit's tool frame at J5's output. Limits: effort N m, velocity rad/s (the gains file's caps). -->
<robot name="tvsyn_arm5">
  <link name="base_link"/>
  <link name="shoulder"><inertial><mass value="0.695"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>
  <link name="upper_arm"><inertial><mass value="1.142"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.012"/></inertial></link>
  <link name="forearm"><inertial><mass value="0.882"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.010" iyz="0" izz="0.010"/></inertial></link>
  <link name="wrist"><inertial><mass value="0.44"/><inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0003" iyz="0" izz="0.0003"/></inertial></link>
  <link name="hand"><inertial><mass value="0.34"/><inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0002"/></inertial></link>
  <link name="pen_tip"/>
  <joint name="J1_base" type="revolute">
    <parent link="base_link"/><child link="shoulder"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="20" velocity="3.4"/>
  </joint>
  <joint name="J2_shoulder" type="revolute">
    <parent link="shoulder"/><child link="upper_arm"/>
    <origin xyz="0 -0.0825 0.055" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.5" upper="3.3" effort="38" velocity="1.8"/>
  </joint>
  <joint name="J3_elbow" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0.325 0 -0.045" rpy="3.141592653589793 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0" upper="3.0" effort="20" velocity="3.4"/>
  </joint>
  <joint name="J4_wrist1" type="revolute">
    <parent link="forearm"/><child link="wrist"/>
    <origin xyz="0.325 0 -0.031" rpy="3.141592653589793 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="2.5" velocity="9.6"/>
  </joint>
  <joint name="J5_wrist2" type="revolute">
    <parent link="wrist"/><child link="hand"/>
    <origin xyz="0 -0.074 0.04" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="2.5" velocity="9.6"/>
  </joint>
  <joint name="pen" type="fixed">
    <parent link="hand"/><child link="pen_tip"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
