<?xml version="1.0"?>
<robot name="can">
  <link name="can">
    <inertial>
      <origin xyz="0 0 0.039" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="0.00045" ixy="0" ixz="0" iyy="0.00045" iyz="0" izz="0.00019"/>
    </inertial>
    <visual name="body">
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/can_body.obj" scale="0.001 0.001 0.001"/></geometry>
    </visual>
    <visual name="top">
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/can_top.obj" scale="0.001 0.001 0.001"/></geometry>
    </visual>
    <collision>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><mesh filename="meshes/can_collision.stl" scale="0.001 0.001 0.001"/></geometry>
    </collision>
  </link>
</robot>
