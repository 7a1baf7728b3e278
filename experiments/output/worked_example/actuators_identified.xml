<?xml version="1.0"?>
<!--
jaxarm export of result.json: law mujoco_position, control period 1 ms
format mujoco: exactly the tuned law
-->
<!-- include it in the arm's model (<include file=...>): timestep is the control period, at which MuJoCo evaluates the actuators -->
<mujoco model="jaxarm gains">
  <option timestep="0.0010000000000000009"/>
  <actuator>
    <position name="shoulder" joint="shoulder" kp="22989.2572473174" kv="96.24392375870818" forcelimited="false"/>
    <position name="elbow" joint="elbow" kp="10377.243171735368" kv="34.39097365298362" forcelimited="false"/>
  </actuator>
</mujoco>
