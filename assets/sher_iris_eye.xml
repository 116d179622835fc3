<mujoco model="sher_iris_eye">
  <compiler angle="radian" autolimits="true" meshdir="meshes"/>
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <joint damping="0"/>
  </default>
  <asset>
    <mesh name="eye_globe" file="eye_globe.stl"/>
    <mesh name="eye_cornea" file="eye_cornea.stl"/>
    <mesh name="eye_retina" file="eye_retina.stl"/>
    <mesh name="eye_lens" file="eye_lens.stl"/>
    <mesh name="eye_port" file="eye_port.stl"/>
  </asset>
  <worldbody>
    <light pos="0.3 0.3 1.0" dir="-0.3 -0.3 -1"/>
    <body name="base_plate" gravcomp="1">
      <geom type="box" pos="0 0.06 0.00635" size="0.08 0.1 0.00635" mass="2" rgba="0.35 0.37 0.42 1"/>
      <body name="linear_1" pos="0 0 0.0127" gravcomp="1">
        <geom type="box" pos="0 0.06 0.02" size="0.05 0.09 0.02" mass="1" rgba="0.75 0.77 0.8 1"/>
        <body name="spacer" pos="0 0 0.04725" gravcomp="1">
          <joint name="q1" type="slide" axis="0 1 0" range="-0.05 0.05" armature="2"/>
          <geom type="box" pos="0 0.06 0.00635" size="0.05 0.07 0.00635" mass="0.5" rgba="0.35 0.37 0.42 1"/>
          <body name="linear_2" pos="0 0 0.0127" gravcomp="1">
            <geom type="box" pos="0 0.06 0.02" size="0.09 0.05 0.02" mass="1" rgba="0.75 0.77 0.8 1"/>
            <body name="z_stage" pos="0 0.0075 0.04725" gravcomp="1">
              <joint name="q2" type="slide" axis="1 0 0" range="-0.05 0.05" armature="2"/>
              <geom type="box" pos="0 0.03 0.08" size="0.03 0.03 0.08" mass="1" rgba="0.75 0.77 0.8 1"/>
              <body name="linear_3" pos="0 0.058 0.15858" gravcomp="1">
                <geom type="box" pos="0 0.02 -0.05" size="0.02 0.02 0.05" mass="0.5" rgba="0.35 0.37 0.42 1"/>
                <body name="rotary_stage" pos="0 0.04725 0" gravcomp="1">
                  <joint name="q3" type="slide" axis="0 0 1" range="-0.05 0.05" armature="2"/>
                  <geom type="cylinder" pos="0 0.03 0" euler="1.5708 0 0" size="0.03 0.03"
                        mass="0.5" rgba="0.75 0.77 0.8 1"/>
                  <body name="SHER_base" pos="0 0.063 0" gravcomp="1">
                    <joint name="q4" type="hinge" axis="0 1 0" range="-0.523598776 0.523598776" armature="0.05"/>
                    <geom type="box" pos="0 0.15 0.0075" size="0.012 0.15 0.0075" mass="0.5"
                          rgba="0.75 0.77 0.8 1"/>
                    <body name="SHER_horizontal1" pos="0 0.304 0.015" gravcomp="1">
                      <joint name="q5" type="hinge" axis="1 0 0" range="-0.523598776 0.523598776" armature="0.02"/>
                      <geom type="capsule" fromto="0 0 0 0 -0.023 0.048" size="0.006"
                            mass="0.1" rgba="0.35 0.37 0.42 1"/>
                      <body name="SHER_vertical1" pos="0 -0.023 0.048" gravcomp="1">
                        <joint name="q5b" type="hinge" axis="1 0 0" armature="0.02"/>
                        <geom type="capsule" fromto="0 0 0 0 0.12 -0.015" size="0.006"
                              mass="0.1" rgba="0.75 0.77 0.8 1"/>
                        <body name="IRIS" pos="0 0.120 -0.015" gravcomp="1">
                          <joint name="q5c" type="hinge" axis="1 0 0" armature="0.02"/>
                          <geom type="box" pos="0 0.011 -0.02" size="0.008 0.012 0.02"
                                mass="0.1" rgba="0.35 0.37 0.42 1"/>
                          <body name="Snake_1" pos="0 0.02177 -0.07628" gravcomp="1">
                            <geom type="capsule" fromto="0 -0.02177 0.07628 0 0 0" size="0.003"
                                  mass="0.05" rgba="0.75 0.77 0.8 1"/>
                            <body name="1_2" pos="0 0.02177 -0.07628" gravcomp="1">
                              <geom type="capsule" fromto="0 -0.02177 0.07628 0 0 0.05"
                                    size="0.002" mass="0.02" rgba="0.35 0.37 0.42 1"/>
                              <geom name="shaft" type="cylinder" size="0.00045 0.025"
                                    pos="0 0 0.025" mass="0.002" rgba="0.85 0.65 0.2 1"/>
                              <site name="snake_base" size="0.0002"/>
                              <site name="shaft_top" pos="0 0 0.05" size="0.0002"/>
                              <site name="fbg_I" pos="0 0 0.0005" size="0.0002"/>
                              <site name="fbg_II" pos="0 0 0.025" size="0.0002"/>
                              <site name="fbg_III" pos="0 0 0.035" size="0.0002"/>
<body name="snake_01a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_01a" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_01b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_01b" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_02a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_02a" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_02b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_02b" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_03a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_03a" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_03b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_03b" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_04a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_04a" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_04b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_04b" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_05a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_05a" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_05b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_05b" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_06a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_06a" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_06b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_06b" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_07a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_07a" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_07b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_07b" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_08a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_08a" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_08b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_08b" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_09a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_09a" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_09b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_09b" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_10a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_10a" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_10b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_10b" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_11a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_11a" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_11b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_11b" type="hinge" axis="0 1 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<body name="snake_12a" pos="0 0 0.00145" gravcomp="1">
<joint name="j_snake_12a" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.7 0.5 0.15 1"/>
<body name="snake_12b" pos="0 0 -0.0016" gravcomp="1">
<joint name="j_snake_12b" type="hinge" axis="1 0 0" range="-0.0654498469498 0.0654498469498" armature="1e-6" damping="1e-6"/>
<geom type="cylinder" size="0.00045 0.0004" mass="5e-6" rgba="0.85 0.65 0.2 1"/>
<site name="tip" pos="0 0 -0.00195" size="0.0002"/>
<geom name="tip_geom" type="capsule" size="0.000405" fromto="0 0 0 0 0 -0.00195" mass="1e-5" rgba="0.85 0.65 0.2 1"/>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
</body>
                            </body>
                          </body>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="eye" pos="0 0.62029 0.16042" quat="0.914502744 0 -0.404579697 0">
      <geom name="eye_globe" type="mesh" mesh="eye_globe" rgba="0.95 0.92 0.88 0.25"/>
      <geom name="eye_cornea" type="mesh" mesh="eye_cornea" rgba="0.7 0.85 1.0 0.2"/>
      <geom name="eye_retina" type="mesh" mesh="eye_retina" rgba="0.85 0.35 0.3 0.55"/>
      <geom name="eye_lens" type="mesh" mesh="eye_lens" rgba="0.6 0.8 1.0 0.35"/>
      <geom name="eye_port" type="mesh" mesh="eye_port" rgba="0.1 0.8 0.3 1"/>
      <site name="eye_center" size="0.0003"/>
      <site name="sclerotomy" pos="0.0085097526 0 0.00773525117" size="0.0003"/>
    </body>
  </worldbody>
  <equality>
    <joint joint1="q5b" joint2="q5" polycoef="0 -1 0 0 0" solref="0.002 1"/>
    <joint joint1="q5c" joint2="q5" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_01b" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_02b" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_03a" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_03b" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_04a" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_04b" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_05a" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_05b" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_06a" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_06b" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_07a" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_07b" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_08a" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_08b" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_09a" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_09b" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_10a" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_10b" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_11a" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_11b" joint2="j_snake_01a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_12a" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
    <joint joint1="j_snake_12b" joint2="j_snake_02a" polycoef="0 1 0 0 0" solref="0.002 1"/>
  </equality>
  <actuator>
    <position name="servo_q1" joint="q1" kp="200000" kv="2000"/>
    <position name="servo_q2" joint="q2" kp="200000" kv="2000"/>
    <position name="servo_q3" joint="q3" kp="200000" kv="2000"/>
    <position name="servo_q4" joint="q4" kp="4000" kv="40"/>
    <position name="servo_q5" joint="q5" kp="6000" kv="60"/>
    <position name="servo_q6" joint="j_snake_01a" kp="0.4" kv="0.004"/>
    <position name="servo_q7" joint="j_snake_02a" kp="0.4" kv="0.004"/>
  </actuator>
</mujoco>
