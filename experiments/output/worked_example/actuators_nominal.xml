<?xml version="1.0"?>
<!--
jaxarm export of result.json: law mujoco_position, control period 1 ms
format mujoco: exactly the tuned law
-->
<!-- include it in the arm's model (<include file=...>): timestep is the control period, at which MuJoCo evaluates the actuators -->
<mujoco model="jaxarm gains">
  <option timestep="0.001"/>
  <actuator>
    <position name="shoulder" joint="shoulder" kp="17985.37985150894" kv="74.20827496322599" forcelimited="false"/>
    <position name="elbow" joint="elbow" kp="10013.186379846164" kv="20.629869040689297" forcelimited="false"/>
  </actuator>
</mujoco>
