<robot name="identified">
  <link name="base"/>
  <link name="link1"><inertial><origin xyz="0.9624786365818179 0.06243631722650281 0.0" rpy="0 0 0"/><mass value="1.0330446801466708"/><inertia ixx="0.03949810011598095" ixy="3.407004327479757e-07" ixz="0.0" iyy="0.03949861261641452" iyz="0.0" izz="1.6698734378595148e-06"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="link1"/><origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit effort="1e6" velocity="1e6" lower="-1e3" upper="1e3"/><dynamics damping="0.4044648650758044"/></joint>
  <link name="link2"><inertial><origin xyz="0.778630606680254 -0.03263885274033871 0.0" rpy="0 0 0"/><mass value="0.9760423069438251"/><inertia ixx="0.1486310189031391" ixy="-0.005563013171064741" ixz="0.0" iyy="0.29858835320456756" iyz="0.0" izz="0.15036984333733017"/></inertial></link>
  <joint name="elbow" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="1.0 0.0 0.0" rpy="0.0 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit effort="1e6" velocity="1e6" lower="-1e3" upper="1e3"/><dynamics damping="0.1999998667165234"/></joint>
  <link name="tool"/>
  <joint name="tool" type="fixed"><parent link="link2"/><child link="tool"/><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/></joint>
</robot>
