<!--
  OpenBot (DIY body) for ProceduralSim, Menagerie style: this folder holds one model.

  Units: metres, kilograms, seconds, radians; torques in N m.
  Frame of the base: x forward, y left, z up; origin on the floor below the wheel axle midpoint.

  Simplifications, and why:
  - The base can slide in x, y, z and turn about z, but cannot pitch or roll. The floor is flat, a
    real OpenBot hardly pitches, and a level camera makes the floor boundary exactly computable
    from horizontal ray casts (sim/sensors.py).
  - Wheels and caster collide as spheres: on a plane a sphere rolls like a wheel and is the
    cheapest contact MuJoCo has. Cylinders are kept as visual geoms only.

  Collision bits (contype/conaffinity): 1 = floor, 2 = obstacles and walls. Wheels and caster
  touch only the floor, the chassis touches only obstacles, obstacles never touch each other.
  Geom groups: 0 = world (seen by camera and rays), 2 = robot visuals, 3 = robot collision.
  The camera render and the ray casts use groups 0 and 1 only, so the robot never sees itself.
-->
<mujoco model="openbot">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.02" integrator="implicitfast" cone="pyramidal">
    <!-- Energy and contact-less stages are off: the robot needs neither. -->
    <flag energy="disable"/>
  </option>

  <default>
    <default class="openbot">
      <geom contype="0" conaffinity="0" group="2" density="0"/>
      <default class="collision_wheel">
        <!-- condim 3: sliding friction only; rolling and torsional friction cost time and are
             negligible on a hard floor. -->
        <!-- solref time constant 0.04 s = 2 x timestep: stiffer contacts chatter at this step. -->
        <geom type="sphere" size="0.033" group="3" contype="0" conaffinity="1" condim="3" priority="1"
              friction="1.0 0.005 0.0001" solref="0.04 1" rgba="0.2 0.2 0.2 1"/>
      </default>
      <default class="collision_caster">
        <!-- Frictionless (condim 1): a swivel caster offers no lateral resistance. -->
        <!-- priority 1 so that this geom's condim wins over the floor's (MuJoCo otherwise takes the
             larger condim of the pair). -->
        <geom type="sphere" size="0.012" group="3" contype="0" conaffinity="1" condim="1" priority="1"
              solref="0.04 1" rgba="0.6 0.6 0.6 1"/>
      </default>
      <default class="collision_chassis">
        <geom type="box" group="3" contype="0" conaffinity="2" condim="1" rgba="0.9 0.3 0.1 0.3"/>
      </default>
      <default class="visual">
        <geom group="2" rgba="0.1 0.1 0.1 1"/>
      </default>
      <default class="wheel">
        <!-- Wheel bearing friction and armature of the 1:48 gearbox (reflected rotor inertia). -->
        <joint type="hinge" axis="0 1 0" damping="0.0005" armature="0.0002" frictionloss="0.001"/>
      </default>
      <default class="tt_motor">
        <!--
          TT gear motor as a DC motor: torque = stall * (u - omega / omega_noload), u in [-1, 1]
          the normalised voltage (PWM). Stall torque 0.08 N m and no-load speed 20 rad/s
          (about 190 rpm at 6 V) are typical TT-motor data; forcerange caps torque at stall.
          gainprm = stall, biasprm = [0, 0, -stall / omega_noload].
        -->
        <general ctrlrange="-1 1" gainprm="0.08" biastype="affine" biasprm="0 0 -0.004"
                 forcerange="-0.08 0.08"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" pos="0 0 0" childclass="openbot">
      <joint name="slide_x" type="slide" axis="1 0 0" limited="false"/>
      <joint name="slide_y" type="slide" axis="0 1 0" limited="false"/>
      <joint name="slide_z" type="slide" axis="0 0 1" limited="false"/>
      <joint name="yaw" type="hinge" axis="0 0 1" limited="false"/>
      <!-- 0.7 kg in all (chassis, battery, phone); the wheels add their own small mass. -->
      <inertial pos="-0.02 0 0.05" mass="0.62" diaginertia="0.0025 0.0035 0.0045"/>
      <!-- Chassis 0.25 x 0.12 x 0.05 m; the wheels stick out to 0.17 m overall width. The
           collision box is the whole 0.25 x 0.17 m footprint (wheels included), 0.02-0.07 m above
           the floor, so that a wheel grazing a wall is a collision too. -->
      <geom name="chassis" class="collision_chassis" size="0.125 0.085 0.025" pos="-0.02 0 0.045"/>
      <geom name="chassis_visual" class="visual" type="box" size="0.125 0.06 0.025" pos="-0.02 0 0.045"
            rgba="0.95 0.55 0.1 1"/>
      <!-- Phone holder and phone: 0.075 x 0.16 m phone standing upright at the front. -->
      <geom name="phone_visual" class="visual" type="box" size="0.004 0.04 0.035" pos="0.095 0 0.09"/>
      <!-- The phone's main camera, 0.1 m above the floor, looking forward (+x). MuJoCo cameras
           look along their -z with +y up. Intrinsics are set per env by sim/world.py. -->
      <camera name="phone" pos="0.105 0 0.1" xyaxes="0 -1 0 0 0 1" fovy="50"/>
      <site name="camera" pos="0.105 0 0.1" size="0.005" group="4"/>
      <!-- Ultrasonic sonar (HC-SR04) in the front bumper; rangefinder casts along the site's +z. -->
      <site name="sonar" pos="0.106 0 0.04" zaxis="1 0 0" size="0.005" group="4"/>
      <!-- IMU of the phone. -->
      <site name="imu" pos="0.095 0 0.09" size="0.005" group="4"/>
      <!-- Bump sensors: touch sites cover the front and back halves of the chassis (contacts lie on
           its surface, so the volumes reach a little beyond it). -->
      <site name="bump_front" type="box" pos="0.0475 0 0.045" size="0.0675 0.095 0.035" group="4"/>
      <site name="bump_back" type="box" pos="-0.0875 0 0.045" size="0.0675 0.095 0.035" group="4"/>

      <body name="left_wheel" pos="0 0.0725 0.033">
        <joint name="left_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="0.04" diaginertia="0.000012 0.000022 0.000012"/>
        <geom name="left_wheel" class="collision_wheel"/>
        <geom name="left_wheel_visual" class="visual" type="cylinder" size="0.033 0.0125"
              quat="0.7071068 0.7071068 0 0"/>
      </body>
      <body name="right_wheel" pos="0 -0.0725 0.033">
        <joint name="right_wheel" class="wheel"/>
        <inertial pos="0 0 0" mass="0.04" diaginertia="0.000012 0.000022 0.000012"/>
        <geom name="right_wheel" class="collision_wheel"/>
        <geom name="right_wheel_visual" class="visual" type="cylinder" size="0.033 0.0125"
              quat="0.7071068 0.7071068 0 0"/>
      </body>
      <!-- Ball caster under the back; its own body so that the bump sites never count its
           floor contact. -->
      <body name="caster" pos="-0.115 0 0.012">
        <geom name="caster" class="collision_caster"/>
      </body>
    </body>
  </worldbody>

  <actuator>
    <general name="left_motor" class="tt_motor" joint="left_wheel"/>
    <general name="right_motor" class="tt_motor" joint="right_wheel"/>
  </actuator>

  <sensor>
    <!-- Wheel encoders: angle (rad) and speed (rad/s). -->
    <jointpos name="left_encoder" joint="left_wheel"/>
    <jointpos name="right_encoder" joint="right_wheel"/>
    <jointvel name="left_wheel_speed" joint="left_wheel"/>
    <jointvel name="right_wheel_speed" joint="right_wheel"/>
    <!-- Phone IMU: rad/s and m/s^2 (gravity included, as a real accelerometer). -->
    <gyro name="gyro" site="imu"/>
    <accelerometer name="accelerometer" site="imu"/>
    <!-- Sonar range (m), -1 when nothing within cutoff; HC-SR04 reaches about 3 m. -->
    <rangefinder name="sonar" site="sonar" cutoff="3.0"/>
    <!-- Bumpers: summed normal contact force (N) in each half. -->
    <touch name="bump_front" site="bump_front"/>
    <touch name="bump_back" site="bump_back"/>
  </sensor>
</mujoco>
