<!-- Position servos on the four end-effector joints. The env sets ctrl = qpos + scaled action
     each control step, so the commanded lead, and with it the push on a blocked tool, is
     bounded: kp * 8 mm = 20 N, within the 25 N force limit. -->
<mujoco>
  <actuator>
    <position name="act_x" joint="ee_x" kp="2500" forcerange="-25 25"/>
    <position name="act_y" joint="ee_y" kp="2500" forcerange="-25 25"/>
    <position name="act_z" joint="ee_z" kp="2500" forcerange="-25 25"/>
    <position name="act_yaw" joint="ee_yaw" kp="5" forcerange="-1 1"/>
  </actuator>
</mujoco>
