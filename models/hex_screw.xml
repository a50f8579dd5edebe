<!-- M10 hex screw head (ISO 4017): 16 mm across flats, 18.48 mm across corners, 6.4 mm high.
     Corners at 0, 60, ... degrees in the screw frame, so flats face +-y. The body origin is
     the head's centre (mid-height): the point a seated wrench's tooltip coincides with.
     A mocap body: fixed to the world, its pose set per env at reset. -->
<mujoco>
  <asset>
    <mesh name="hex_head" vertex="0.009238 0.000000 -0.003200 0.004619 0.008000 -0.003200
      -0.004619 0.008000 -0.003200 -0.009238 0.000000 -0.003200 -0.004619 -0.008000 -0.003200
      0.004619 -0.008000 -0.003200 0.009238 0.000000 0.003200 0.004619 0.008000 0.003200
      -0.004619 0.008000 0.003200 -0.009238 0.000000 0.003200 -0.004619 -0.008000 0.003200
      0.004619 -0.008000 0.003200"/>
  </asset>
  <worldbody>
    <body name="screw" mocap="true" pos="0 0 0.01">
      <geom name="screw_head" class="screw" type="mesh" mesh="hex_head"/>
      <geom name="screw_shank" class="visual" type="capsule" fromto="0 0 -0.0032 0 0 -0.04"
            size="0.005" rgba="0.6 0.55 0.35 1"/>
      <geom name="screw_washer" class="visual" type="cylinder" pos="0 0 -0.0037"
            size="0.0105 0.0005" rgba="0.5 0.5 0.5 1"/>
      <site name="screw" size="0.002" rgba="1 0.8 0 1"/>
    </body>
  </worldbody>
</mujoco>
