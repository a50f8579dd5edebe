<!-- Flat screwdriver held vertically below the end-effector: a 6 mm wide, 1.5 mm thick blade
     (4 mm of it collides), a shaft and a handle (visual). The blade is wide along the tool's x.
     Origin = the blade tip's centre: where the slot's bottom centre sits when seated
     (peg-in-hole). -->
<mujoco model="screwdriver">
  <include file="common.xml"/>
  <include file="slotted_screw.xml"/>
  <worldbody>
    <body name="ee" pos="0 0 0">
      <include file="end_effector.xml"/>
      <body name="tool" pos="0 0 -0.11">
        <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
        <geom name="blade" class="tool" type="box" size="0.003 0.00075 0.002" pos="0 0 0.002"/>
        <geom name="shaft" class="visual" type="capsule" fromto="0 0 0.004 0 0 0.07"
              size="0.0025" rgba="0.62 0.64 0.68 1"/>
        <geom name="handle" class="visual" type="capsule" fromto="0 0 0.07 0 0 0.105"
              size="0.009" rgba="0.85 0.45 0.1 1"/>
        <site name="tooltip" size="0.0015" rgba="0 1 0 1"/>
      </body>
    </body>
  </worldbody>
  <include file="actuators.xml"/>
</mujoco>
