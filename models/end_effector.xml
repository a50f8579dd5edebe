<!-- The robot's end-effector: slides in x, y, z and a hinge about the vertical axis, included
     inside <body name="ee">. The body sits at the world origin, so qpos[0:3] is its position
     and qpos[3] its yaw. Damping is critical for the body's 0.7 kg (ee + tool). -->
<mujoco>
  <inertial pos="0 0 0" mass="0.5" diaginertia="0.002 0.002 0.002"/>
  <joint name="ee_x" type="slide" axis="1 0 0" damping="84"/>
  <joint name="ee_y" type="slide" axis="0 1 0" damping="84"/>
  <joint name="ee_z" type="slide" axis="0 0 1" damping="84"/>
  <joint name="ee_yaw" type="hinge" axis="0 0 1" damping="0.32"/>
  <geom name="flange" class="visual" type="box" size="0.018 0.018 0.006"
        rgba="0.25 0.35 0.6 1"/>
  <site name="ee" size="0.003" rgba="0.2 0.4 1 1"/>
</mujoco>
