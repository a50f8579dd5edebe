<!-- Open-end (normal) wrench for a 16 mm hex: two parallel jaws 17 mm apart (0.5 mm clearance
     a side), 20 mm deep, 6 mm thick, and a flat throat. The jaws open along the tool's +x:
     the wrench slides onto the head from the side. The tool body's origin (site "tooltip") is
     where the head's centre sits when seated, a corner touching the throat. -->
<mujoco model="normal_wrench">
  <include file="common.xml"/>
  <include file="hex_screw.xml"/>
  <worldbody>
    <body name="ee" pos="0 0 0">
      <include file="end_effector.xml"/>
      <body name="tool" pos="0.13 0 -0.05">
        <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
        <geom name="jaw_pos" class="tool" type="box" size="0.010 0.002 0.003"
              pos="0.0008 0.0105 0"/>
        <geom name="jaw_neg" class="tool" type="box" size="0.010 0.002 0.003"
              pos="0.0008 -0.0105 0"/>
        <geom name="throat" class="tool" type="box" size="0.002 0.0125 0.003"
              pos="-0.011238 0 0"/>
        <geom name="handle" class="visual" type="box" size="0.0584 0.006 0.0025"
              pos="-0.0716 0 0" rgba="0.62 0.64 0.68 1"/>
        <geom name="grip" class="visual" type="capsule" fromto="-0.13 0 0 -0.13 0 0.05"
              size="0.006" rgba="0.25 0.35 0.6 1"/>
        <site name="tooltip" size="0.002" rgba="0 1 0 1"/>
      </body>
    </body>
  </worldbody>
  <include file="actuators.xml"/>
</mujoco>
