<!-- Ratchet (socket) wrench: a complete hexagonal hole, 17 mm across flats (0.5 mm clearance a
     side), 2 mm walls, 8 mm deep, closed by a cap: it must come down over the head
     (hole-on-peg). Origin = the head's centre when the head's top touches the cap. -->
<mujoco model="ratchet_wrench">
  <include file="common.xml"/>
  <include file="hex_screw.xml"/>
  <worldbody>
    <body name="ee" pos="0 0 0">
      <include file="end_effector.xml"/>
      <body name="tool" pos="0.12 0 -0.04">
        <inertial pos="0 0 0" mass="0.2" diaginertia="0.0001 0.0001 0.0001"/>
        <geom name="socket_wall_0" class="tool" type="box" size="0.001 0.006062 0.004"
              pos="0.008227 0.004750 -0.0008" euler="0 0 30"/>
        <geom name="socket_wall_1" class="tool" type="box" size="0.001 0.006062 0.004"
              pos="0.000000 0.009500 -0.0008" euler="0 0 90"/>
        <geom name="socket_wall_2" class="tool" type="box" size="0.001 0.006062 0.004"
              pos="-0.008227 0.004750 -0.0008" euler="0 0 150"/>
        <geom name="socket_wall_3" class="tool" type="box" size="0.001 0.006062 0.004"
              pos="-0.008227 -0.004750 -0.0008" euler="0 0 210"/>
        <geom name="socket_wall_4" class="tool" type="box" size="0.001 0.006062 0.004"
              pos="0.000000 -0.009500 -0.0008" euler="0 0 270"/>
        <geom name="socket_wall_5" class="tool" type="box" size="0.001 0.006062 0.004"
              pos="0.008227 -0.004750 -0.0008" euler="0 0 330"/>
        <geom name="socket_cap" class="tool" type="box" size="0.011 0.011 0.001"
              pos="0 0 0.0042"/>
        <geom name="ratchet_head" class="visual" type="cylinder" size="0.016 0.004"
              pos="0 0 0.0092" rgba="0.3 0.3 0.32 1"/>
        <geom name="handle" class="visual" type="box" size="0.052 0.007 0.003"
              pos="-0.068 0 0.0092" rgba="0.3 0.3 0.32 1"/>
        <geom name="grip" class="visual" type="capsule" fromto="-0.12 0 0.0092 -0.12 0 0.04"
              size="0.006" rgba="0.25 0.35 0.6 1"/>
        <site name="tooltip" size="0.002" rgba="0 1 0 1"/>
      </body>
    </body>
  </worldbody>
  <include file="actuators.xml"/>
</mujoco>
