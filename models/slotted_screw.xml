<!-- Slotted cheese-head screw (ISO 1207 M6 sized): head 10 mm across, 4 mm high, slot 2.5 mm
     wide and 2 mm deep along the screw's x axis (widened from the real 1.6 mm so the 1.5 mm
     blade has 0.5 mm clearance a side in soft contact, docs/TASKS.md). The head is three
     convex pieces: a 12-gon disk below the slot and two D-shaped halves beside it. The body
     origin is the centre of the slot's bottom: where a seated blade's tip sits. -->
<mujoco>
  <asset>
    <mesh name="slot_base" vertex="0.005000 0.000000 -0.002000 0.004330 0.002500 -0.002000
      0.002500 0.004330 -0.002000 0.000000 0.005000 -0.002000 -0.002500 0.004330 -0.002000
      -0.004330 0.002500 -0.002000 -0.005000 0.000000 -0.002000 -0.004330 -0.002500 -0.002000
      -0.002500 -0.004330 -0.002000 0.000000 -0.005000 -0.002000 0.002500 -0.004330 -0.002000
      0.004330 -0.002500 -0.002000 0.005000 0.000000 0.000000 0.004330 0.002500 0.000000
      0.002500 0.004330 0.000000 0.000000 0.005000 0.000000 -0.002500 0.004330 0.000000
      -0.004330 0.002500 0.000000 -0.005000 0.000000 0.000000 -0.004330 -0.002500 0.000000
      -0.002500 -0.004330 0.000000 0.000000 -0.005000 0.000000 0.002500 -0.004330 0.000000
      0.004330 -0.002500 0.000000"/>
    <mesh name="slot_half_pos" vertex="0.004841 0.001250 0.000000 0.004330 0.002500 0.000000
      0.002500 0.004330 0.000000 0.000000 0.005000 0.000000 -0.002500 0.004330 0.000000
      -0.004330 0.002500 0.000000 -0.004841 0.001250 0.000000 0.004841 0.001250 0.002000
      0.004330 0.002500 0.002000 0.002500 0.004330 0.002000 0.000000 0.005000 0.002000
      -0.002500 0.004330 0.002000 -0.004330 0.002500 0.002000 -0.004841 0.001250 0.002000"/>
    <mesh name="slot_half_neg" vertex="0.004841 -0.001250 0.000000 0.004330 -0.002500 0.000000
      0.002500 -0.004330 0.000000 0.000000 -0.005000 0.000000 -0.002500 -0.004330 0.000000
      -0.004330 -0.002500 0.000000 -0.004841 -0.001250 0.000000 0.004841 -0.001250 0.002000
      0.004330 -0.002500 0.002000 0.002500 -0.004330 0.002000 0.000000 -0.005000 0.002000
      -0.002500 -0.004330 0.002000 -0.004330 -0.002500 0.002000 -0.004841 -0.001250 0.002000"/>
  </asset>
  <worldbody>
    <body name="screw" mocap="true" pos="0 0 0.01">
      <geom name="screw_base" class="screw" type="mesh" mesh="slot_base"/>
      <geom name="screw_half_pos" class="screw" type="mesh" mesh="slot_half_pos"/>
      <geom name="screw_half_neg" class="screw" type="mesh" mesh="slot_half_neg"/>
      <geom name="screw_shank" class="visual" type="capsule" fromto="0 0 -0.002 0 0 -0.04"
            size="0.003" rgba="0.6 0.55 0.35 1"/>
      <site name="screw" size="0.0015" rgba="1 0.8 0 1"/>
    </body>
  </worldbody>
</mujoco>
