<!-- Pipe wrench: a deep, wide jaw (20 mm between the heel jaw and the hook jaw, 30 mm deep)
     whose hook jaw ends in a 2.5 mm inward lip, narrowing the mouth to 17.5 mm: the head
     passes the mouth only within about 11 degrees of alignment and is then held behind the
     hook, with 3.25 mm of play toward the hook jaw. Opens along the tool's +x; origin = the
     head's centre when seated against the throat, 0.75 mm off the heel jaw. -->
<mujoco model="pipe_wrench">
  <include file="common.xml"/>
  <include file="hex_screw.xml"/>
  <worldbody>
    <body name="ee" pos="0 0 0">
      <include file="end_effector.xml"/>
      <body name="tool" pos="0.16 0 -0.05">
        <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
        <geom name="heel_jaw" class="tool" type="box" size="0.015 0.0025 0.0035"
              pos="0.005762 -0.01125 0"/>
        <geom name="hook_jaw" class="tool" type="box" size="0.015 0.002 0.0035"
              pos="0.005762 0.01325 0"/>
        <geom name="hook_lip" class="tool" type="box" size="0.002 0.00125 0.0035"
              pos="0.018762 0.01 0"/>
        <geom name="throat" class="tool" type="box" size="0.003 0.0145 0.0035"
              pos="-0.012238 0.00075 0"/>
        <geom name="handle" class="visual" type="box" size="0.0724 0.007 0.004"
              pos="-0.0876 0 0" rgba="0.55 0.18 0.15 1"/>
        <geom name="adjust_nut" class="visual" type="cylinder" size="0.006 0.0035"
              pos="0.006 0.0225 0" euler="90 0 0" rgba="0.5 0.5 0.5 1"/>
        <geom name="grip" class="visual" type="capsule" fromto="-0.16 0 0 -0.16 0 0.05"
              size="0.006" rgba="0.25 0.35 0.6 1"/>
        <site name="tooltip" size="0.002" rgba="0 1 0 1"/>
      </body>
    </body>
  </worldbody>
  <include file="actuators.xml"/>
</mujoco>
