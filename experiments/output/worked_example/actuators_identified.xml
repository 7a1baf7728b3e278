<?xml version="1.0"?>
<!--
jaxarm export of result.json: law mujoco_position, control period 1 ms
format mujoco: exactly the tuned law
-->
<!-- include it in the arm's model (<include file=...>): timestep is the control period, at which MuJoCo evaluates the actuators -->
<mujoco model="jaxarm gains">
  <option timestep="0.0010000000000000009"/>
  <actuator>
    <position name="shoulder" joint="shoulder" kp="19866.24208318189" kv="94.51509591288176" forcelimited="false"/>
    <position name="elbow" joint="elbow" kp="11620.143107648762" kv="34.870827027994" forcelimited="false"/>
  </actuator>
</mujoco>
