<!-- The OpenBot on an empty floor, for looking at the model alone:
       python -m mujoco.viewer --mjcf=sim/robot/openbot/scene.xml
     The sim itself builds its worlds from openbot.xml (sim/world.py), not from this file.
     Floor squares are 0.1 m. -->
<mujoco model="openbot scene">
  <include file="openbot.xml"/>

  <!-- Where the viewer and the picture (render.py) look: the robot, 0.3 m across. -->
  <statistic center="-0.01 0 0.05" extent="0.3"/>

  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
    <rgba haze="0.15 0.25 0.35 1"/>
    <global azimuth="150" elevation="-25"/>
  </visual>

  <asset>
    <texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="512" height="3072"/>
    <!-- One texture tile is 2 x 2 squares; measured: texrepeat 10 per metre makes each square 0.1 m. -->
    <texture type="2d" name="floor" builtin="checker" rgb1="0.75 0.72 0.68"
             rgb2="0.68 0.65 0.61" width="300" height="300"/>
    <material name="floor" texture="floor" texuniform="true" texrepeat="10 10" reflectance="0"/>
  </asset>

  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="5 5 0.05" contype="1" conaffinity="0" solref="0.04 1"
          material="floor"/>
  </worldbody>
</mujoco>
