<robot name="identified">
  <link name="base"/>
  <link name="link1"><inertial><origin xyz="0.9622632204006216 0.062262230810312 0.0" rpy="0 0 0"/><mass value="1.0333388017099767"/><inertia ixx="0.03958696464370008" ixy="2.0635251267442367e-07" ixz="0.0" iyy="0.039587279195688496" iyz="0.0" izz="9.586516598325545e-07"/></inertial></link>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="link1"/><origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit effort="1e6" velocity="1e6" lower="-1e3" upper="1e3"/><dynamics damping="0.40153117485069517"/></joint>
  <link name="link2"><inertial><origin xyz="0.7786581822966498 -0.03269192676149387 0.0" rpy="0 0 0"/><mass value="0.9760098637955079"/><inertia ixx="0.14858248500615195" ixy="-0.005575645632924356" ixz="0.0" iyy="0.298611457093824" iyz="0.0" izz="0.15044301302190421"/></inertial></link>
  <joint name="elbow" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="1.0 0.0 0.0" rpy="0.0 -0.0 0.0"/><axis xyz="0.0 0.0 1.0"/><limit effort="1e6" velocity="1e6" lower="-1e3" upper="1e3"/><dynamics damping="0.19996124897089168"/></joint>
  <link name="tool"/>
  <joint name="tool" type="fixed"><parent link="link2"/><child link="tool"/><origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/></joint>
</robot>
