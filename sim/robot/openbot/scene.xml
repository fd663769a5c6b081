<!-- The OpenBot on an empty floor, for looking at the model alone (python -m mujoco.viewer). -->
<mujoco model="openbot scene">
  <include file="openbot.xml"/>
  <visual>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3"/>
  </visual>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="5 5 0.05" contype="1" conaffinity="0" solref="0.04 1"
          rgba="0.75 0.72 0.68 1"/>
  </worldbody>
</mujoco>
