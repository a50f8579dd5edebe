<!-- Shared by every ToolGym task: solver options, contact defaults, visuals, floor.
     Numbers and their reasons: docs/TASKS.md. -->
<mujoco>
  <compiler angle="degree" autolimits="true"/>
  <!-- 4 ms physics step, 5 substeps per control step (50 Hz control). Gravity is off: the
       robot's own controller compensates it, only the actuated end-effector is simulated.
       Newton with few iterations: the solver loop runs until the slowest env of a batch
       converges, so iterations bound the cost of a step. -->
  <option timestep="0.004" integrator="implicitfast" solver="Newton" iterations="8"
          ls_iterations="8" gravity="0 0 0" cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <size memory="1M"/>
  <visual>
    <global offwidth="640" offheight="480"/>
    <quality shadowsize="2048"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.6 0.6 0.6"/>
  </visual>
  <default>
    <!-- Stiff, well-damped contacts: solimp near 1 keeps steady-state penetration under
         the actuators' 25 N limit below 0.1 mm (measured, docs/TASKS.md). The envs load
         this file with solimp dmin/dmax set to 0.8/0.9 by default (TaskConfig.contact =
         "soft", docs/DESIGN.md); contact="stiff" keeps these values. -->
    <geom solref="0.008 1" solimp="0.99 0.999 0.001" friction="0.3 0.005 0.0001" margin="0"
          gap="0"/>
    <!-- Only tool-vs-screw pairs collide: tool geoms have contype 1, screw geoms
         conaffinity 1, everything else neither. -->
    <default class="tool">
      <geom contype="1" conaffinity="0" rgba="0.62 0.64 0.68 1"/>
    </default>
    <default class="screw">
      <geom contype="0" conaffinity="1" rgba="0.78 0.68 0.32 1"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1"/>
    </default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.22 0.24 0.28" rgb2="0.28 0.30 0.34"/>
    <material name="floor" texture="grid" texrepeat="20 20"/>
  </asset>
  <worldbody>
    <light pos="0.1 -0.2 0.5" dir="-0.2 0.4 -1" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" class="visual" type="plane" size="0.3 0.3 0.01" pos="0 0 -0.03"
          material="floor"/>
    <camera name="overview" pos="0.16 -0.30 0.22" xyaxes="0.88 0.47 0 -0.25 0.47 0.85"/>
    <camera name="closeup" mode="targetbody" target="screw" pos="0.08 -0.10 0.10"/>
  </worldbody>
</mujoco>
