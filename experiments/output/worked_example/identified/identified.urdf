<robot name="identified">
  <link name="base"/>
  <link name="link1"><inertial><origin xyz="0.9624207478248821 0.06251972744079076 0.0" rpy="0 0 0"/><mass value="1.0316664512057285"/><inertia ixx="0.0401912255487779" ixy="3.676115920767109e-07" ixz="0.0" iyy="0.040191794434535244" iyz="0.0" izz="1.753724768072118e-06"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="link1"/><origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit effort="1e6" velocity="1e6" lower="-1e3" upper="1e3"/><dynamics damping="0.4044648653361614"/></joint>
  <link name="link2"><inertial><origin xyz="0.7775263139967998 -0.03259256270870306 0.0" rpy="0 0 0"/><mass value="0.9774285447279082"/><inertia ixx="0.14863107307091197" ixy="-0.005579296596171002" ixz="0.0" iyy="0.2994290101058422" iyz="0.0" izz="0.15121055446798937"/></inertial></link>
  <joint name="elbow" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="1.0 0.0 0.0" rpy="0.0 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit effort="1e6" velocity="1e6" lower="-1e3" upper="1e3"/><dynamics damping="0.19999986670866748"/></joint>
  <link name="tool"/>
  <joint name="tool" type="fixed"><parent link="link2"/><child link="tool"/><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/></joint>
</robot>
