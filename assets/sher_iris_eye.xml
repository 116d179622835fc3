<mujoco model="sher_iris_eye">
  <compiler angle="radian" meshdir="meshes"/>

  <option timestep="0.001">
    <flag contact="disable"/>
  </option>

  <default>
    <geom contype="0" conaffinity="0" density="0"/>
  </default>

  <asset>
    <mesh name="eye_globe" content_type="model/stl" file="eye_globe.stl"/>
    <mesh name="eye_cornea" content_type="model/stl" file="eye_cornea.stl"/>
    <mesh name="eye_retina" content_type="model/stl" file="eye_retina.stl"/>
    <mesh name="eye_lens" content_type="model/stl" file="eye_lens.stl"/>
    <mesh name="eye_port" content_type="model/stl" file="eye_port.stl"/>
  </asset>

  <worldbody>
    <light pos="0.3 0.3 1" dir="-0.276172 -0.276172 -0.920575"/>
    <body name="base_plate" gravcomp="1">
      <geom size="0.08 0.1 0.00635" pos="0 0.06 0.00635" type="box" rgba="0.35 0.37 0.42 1" mass="2"/>
      <body name="linear_1" pos="0 0 0.0127" gravcomp="1">
        <geom size="0.05 0.09 0.02" pos="0 0.06 0.02" type="box" rgba="0.75 0.77 0.8 1" mass="1"/>
        <body name="spacer" pos="0 0 0.04725" gravcomp="1">
          <joint name="q1" type="slide" range="-0.05 0.05" armature="2" axis="0 1 0"/>
          <geom size="0.05 0.07 0.00635" pos="0 0.06 0.00635" type="box" rgba="0.35 0.37 0.42 1" mass="0.5"/>
          <body name="linear_2" pos="0 0 0.0127" gravcomp="1">
            <geom size="0.09 0.05 0.02" pos="0 0.06 0.02" type="box" rgba="0.75 0.77 0.8 1" mass="1"/>
            <body name="z_stage" pos="0 0.0075 0.04725" gravcomp="1">
              <joint name="q2" type="slide" range="-0.05 0.05" armature="2" axis="1 0 0"/>
              <geom size="0.03 0.03 0.08" pos="0 0.03 0.08" type="box" rgba="0.75 0.77 0.8 1" mass="1"/>
              <body name="linear_3" pos="0 0.058 0.15858" gravcomp="1">
                <geom size="0.02 0.02 0.05" pos="0 0.02 -0.05" type="box" rgba="0.35 0.37 0.42 1" mass="0.5"/>
                <body name="rotary_stage" pos="0 0.04725 0" gravcomp="1">
                  <joint name="q3" type="slide" range="-0.05 0.05" armature="2"/>
                  <geom size="0.03 0.03" pos="0 0.03 0" quat="0.707105 0.707108 0 0" type="cylinder" rgba="0.75 0.77 0.8 1" mass="0.5"/>
                  <body name="SHER_base" pos="0 0.063 0" gravcomp="1">
                    <joint name="q4" range="-0.523599 0.523599" armature="0.05" axis="0 1 0"/>
                    <geom size="0.012 0.15 0.0075" pos="0 0.15 0.0075" type="box" rgba="0.75 0.77 0.8 1" mass="0.5"/>
                    <body name="SHER_horizontal1" pos="0 0.304 0.015" gravcomp="1">
                      <joint name="q5" range="-0.523599 0.523599" armature="0.02" axis="1 0 0"/>
                      <geom size="0.006 0.026613" pos="0 -0.0115 0.024" quat="0.221567 -0.975145 0 0" type="capsule" rgba="0.35 0.37 0.42 1" mass="0.1"/>
                      <body name="SHER_vertical1" pos="0 -0.023 0.048" gravcomp="1">
                        <joint name="q5b" armature="0.02" axis="1 0 0"/>
                        <geom size="0.006 0.0604669" pos="0 0.06 -0.0075" quat="0.749678 0.661803 0 0" type="capsule" rgba="0.75 0.77 0.8 1" mass="0.1"/>
                        <body name="IRIS" pos="0 0.12 -0.015" gravcomp="1">
                          <joint name="q5c" armature="0.02" axis="1 0 0"/>
                          <geom size="0.008 0.012 0.02" pos="0 0.011 -0.02" type="box" rgba="0.35 0.37 0.42 1" mass="0.1"/>
                          <body name="Snake_1" pos="0 0.02177 -0.07628" gravcomp="1">
                            <geom size="0.003 0.0396629" pos="0 -0.010885 0.03814" quat="0.990355 0.138555 0 0" type="capsule" rgba="0.75 0.77 0.8 1" mass="0.05"/>
                            <body name="1_2" pos="0 0.02177 -0.07628" gravcomp="1">
                              <geom size="0.002 0.0170629" pos="0 -0.010885 0.06314" quat="0.940769 0.339049 0 0" type="capsule" rgba="0.35 0.37 0.42 1" mass="0.02"/>
                              <geom name="shaft" size="0.00045 0.025" pos="0 0 0.025" type="cylinder" rgba="0.85 0.65 0.2 1" mass="0.002"/>
                              <site name="snake_base" size="0.0002"/>
                              <site name="shaft_top" size="0.0002" pos="0 0 0.05"/>
                              <site name="fbg_I" size="0.0002" pos="0 0 0.0005"/>
                              <site name="fbg_II" size="0.0002" pos="0 0 0.025"/>
                              <site name="fbg_III" size="0.0002" pos="0 0 0.035"/>
                              <body name="snake_01a" pos="0 0 0.00145" gravcomp="1">
                                <joint name="j_snake_01a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                <body name="snake_01b" pos="0 0 -0.0016" gravcomp="1">
                                  <joint name="j_snake_01b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                  <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                  <body name="snake_02a" pos="0 0 0.00145" gravcomp="1">
                                    <joint name="j_snake_02a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                    <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                    <body name="snake_02b" pos="0 0 -0.0016" gravcomp="1">
                                      <joint name="j_snake_02b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                      <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                      <body name="snake_03a" pos="0 0 0.00145" gravcomp="1">
                                        <joint name="j_snake_03a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                        <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                        <body name="snake_03b" pos="0 0 -0.0016" gravcomp="1">
                                          <joint name="j_snake_03b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                          <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                          <body name="snake_04a" pos="0 0 0.00145" gravcomp="1">
                                            <joint name="j_snake_04a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                            <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                            <body name="snake_04b" pos="0 0 -0.0016" gravcomp="1">
                                              <joint name="j_snake_04b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                              <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                              <body name="snake_05a" pos="0 0 0.00145" gravcomp="1">
                                                <joint name="j_snake_05a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                                <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                                <body name="snake_05b" pos="0 0 -0.0016" gravcomp="1">
                                                  <joint name="j_snake_05b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                                  <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                                  <body name="snake_06a" pos="0 0 0.00145" gravcomp="1">
                                                    <joint name="j_snake_06a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                                    <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                                    <body name="snake_06b" pos="0 0 -0.0016" gravcomp="1">
                                                      <joint name="j_snake_06b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                                      <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                                      <body name="snake_07a" pos="0 0 0.00145" gravcomp="1">
                                                        <joint name="j_snake_07a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                                        <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                                        <body name="snake_07b" pos="0 0 -0.0016" gravcomp="1">
                                                          <joint name="j_snake_07b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                                          <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                                          <body name="snake_08a" pos="0 0 0.00145" gravcomp="1">
                                                            <joint name="j_snake_08a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                                            <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                                            <body name="snake_08b" pos="0 0 -0.0016" gravcomp="1">
                                                              <joint name="j_snake_08b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                                              <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                                              <body name="snake_09a" pos="0 0 0.00145" gravcomp="1">
                                                                <joint name="j_snake_09a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                                                <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                                                <body name="snake_09b" pos="0 0 -0.0016" gravcomp="1">
                                                                  <joint name="j_snake_09b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                                                  <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                                                  <body name="snake_10a" pos="0 0 0.00145" gravcomp="1">
                                                                    <joint name="j_snake_10a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                                                    <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                                                    <body name="snake_10b" pos="0 0 -0.0016" gravcomp="1">
                                                                      <joint name="j_snake_10b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                                                      <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                                                      <body name="snake_11a" pos="0 0 0.00145" gravcomp="1">
                                                                        <joint name="j_snake_11a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                                                        <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                                                        <body name="snake_11b" pos="0 0 -0.0016" gravcomp="1">
                                                                          <joint name="j_snake_11b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="0 1 0"/>
                                                                          <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                                                          <body name="snake_12a" pos="0 0 0.00145" gravcomp="1">
                                                                            <joint name="j_snake_12a" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                                                            <geom size="0.00045 0.0004" type="cylinder" rgba="0.7 0.5 0.15 1" mass="5e-06"/>
                                                                            <body name="snake_12b" pos="0 0 -0.0016" gravcomp="1">
                                                                              <joint name="j_snake_12b" range="-0.0654498 0.0654498" armature="1e-06" damping="1e-06" axis="1 0 0"/>
                                                                              <geom size="0.00045 0.0004" type="cylinder" rgba="0.85 0.65 0.2 1" mass="5e-06"/>
                                                                              <geom name="tip_geom" size="0.000405 0.000975" pos="0 0 -0.000975" type="capsule" rgba="0.85 0.65 0.2 1" mass="1e-05"/>
                                                                              <site name="tip" size="0.0002" pos="0 0 -0.00195"/>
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
    <body name="eye" pos="0 0.62029 0.16042" quat="0.914503 0 -0.40458 0">
      <inertial pos="0 0 0" mass="0.0075" diaginertia="4.32e-07 4.32e-07 4.32e-07"/>
      <joint name="eye_rx" stiffness="0.0165" damping="0.0033" axis="0.672631 0 -0.739978"/>
      <joint name="eye_ry" stiffness="0.0165" damping="0.0033" axis="0 1 0"/>
      <joint name="eye_rz" stiffness="0.0165" damping="0.0033" axis="0.739978 0 0.672631"/>
      <geom name="eye_globe" quat="1 0 0 0" type="mesh" rgba="0.95 0.92 0.88 0.25" mesh="eye_globe"/>
      <geom name="eye_cornea" quat="1 0 0 0" type="mesh" rgba="0.7 0.85 1 0.2" mesh="eye_cornea"/>
      <geom name="eye_retina" quat="1 0 0 0" type="mesh" rgba="0.85 0.35 0.3 0.55" mesh="eye_retina"/>
      <geom name="eye_lens" quat="1 0 0 0" type="mesh" rgba="0.6 0.8 1 0.35" mesh="eye_lens"/>
      <geom name="eye_port" type="mesh" rgba="0.1 0.8 0.3 1" mesh="eye_port"/>
      <site name="eye_center" size="0.0003"/>
      <site name="sclerotomy" size="0.0003" pos="0.00850975 0 0.00773525"/>
    </body>
  </worldbody>

  <equality>
    <joint joint1="q5b" joint2="q5" polycoef="0 -1 0 0 0" solref="0.002"/>
    <joint joint1="q5c" joint2="q5" solref="0.002"/>
    <joint joint1="j_snake_01b" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_02b" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_03a" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_03b" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_04a" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_04b" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_05a" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_05b" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_06a" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_06b" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_07a" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_07b" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_08a" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_08b" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_09a" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_09b" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_10a" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_10b" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_11a" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_11b" joint2="j_snake_01a" solref="0.002"/>
    <joint joint1="j_snake_12a" joint2="j_snake_02a" solref="0.002"/>
    <joint joint1="j_snake_12b" joint2="j_snake_02a" solref="0.002"/>
  </equality>

  <actuator>
    <general name="servo_q1" joint="q1" input="pos" biastype="affine" gainprm="200000" biasprm="0 -200000 -2000"/>
    <general name="servo_q2" joint="q2" input="pos" biastype="affine" gainprm="200000" biasprm="0 -200000 -2000"/>
    <general name="servo_q3" joint="q3" input="pos" biastype="affine" gainprm="200000" biasprm="0 -200000 -2000"/>
    <general name="servo_q4" joint="q4" input="pos" biastype="affine" gainprm="4000" biasprm="0 -4000 -40"/>
    <general name="servo_q5" joint="q5" input="pos" biastype="affine" gainprm="6000" biasprm="0 -6000 -60"/>
    <general name="servo_q6" joint="j_snake_01a" input="pos" biastype="affine" gainprm="0.4" biasprm="0 -0.4 -0.004"/>
    <general name="servo_q7" joint="j_snake_02a" input="pos" biastype="affine" gainprm="0.4" biasprm="0 -0.4 -0.004"/>
  </actuator>
</mujoco>
