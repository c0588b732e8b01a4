<?xml version="1.0"?>
<!--
  aerosonde_uav: JSBSim model of the Aerosonde small fixed-wing UAV, written for
  this project from the published model of

    R. W. Beard and T. W. McLain, "Small Unmanned Aircraft: Theory and
    Practice", Princeton University Press, 2012, chapter 4 and appendix E
    (Aerosonde parameters), with the updated values of the book's supplement
    and errata (uavbook.byu.edu): mass, inertias, geometry, aerodynamic
    derivatives and the motor/propeller model (McLain's "Propeller thrust and
    torque model" addendum).

  Conventions (the book's and JSBSim's, which agree):
    elevator > 0: trailing edge down, nose-down moment (Cm_de < 0)
    aileron  > 0: right roll (Cl_da > 0)
    rudder   > 0: trailing edge left, nose-left yaw (Cn_dr < 0)
  All moment coefficients are about the CG, so the aerodynamic reference
  point (AERORP) is placed at the CG.

  Deviations from the book, each chosen on purpose:
  * Stall: the book blends the linear lift curve into flat-plate lift,
      CL = (1 - s) (CL0 + CLa a) + s 2 sign(a) sin^2(a) cos(a),
      s  = (1 + e^-M(a-a0) + e^M(a+a0)) / ((1 + e^-M(a-a0)) (1 + e^M(a+a0))),
    with M = 50 and a0 = 0.47 rad (27 deg). We keep the formula but use
    a0 = 0.30 rad so the lift curve peaks at CLmax = 1.516 at 14.5 deg and
    breaks down past 15-16 deg, a typical stall angle for such a wing.
  * Drag: the book's parabolic polar CD = CDp + (CL0 + CLa a)^2 / (pi e AR)
    with CDp = CD0 = 0.043, e = 0.9, AR = b^2/S = 15.24 (pi e AR = 43.10).
    The elevator drag term CD_de uses |de| so deflection never lowers drag.
  * Elevator travel is +-45 deg (the equivalent elevator of the Aerosonde's
    V-tail): the model's large static margin (Cm_a / CL_a = -0.49) needs
    ~39 deg of up elevator to reach CLmax, so +-30 deg could never stall it.
    Ailerons and rudder travel +-30 deg; all surfaces rate-limited to
    300 deg/s behind a 25 ms first-order servo lag.
  * The CL and CD tables below were generated from the formulas above
    (alpha in rad); JSBSim clamps alpha outside +-90 deg to the end values.
-->
<fdm_config name="aerosonde_uav" version="2.0" release="BETA">

  <fileheader>
    <author> flightsim project </author>
    <filecreationdate> 2026-12-12 </filecreationdate>
    <version> 1.0 </version>
    <description> Aerosonde small UAV after Beard and McLain (2012), electric pusher </description>
    <reference refID="BeardMcLain2012"
               author="R. W. Beard, T. W. McLain"
               title="Small Unmanned Aircraft: Theory and Practice, Princeton University Press (with supplement and errata)"
               date="2012"/>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.55 </wingarea>
    <wingspan unit="M"> 2.8956 </wingspan>
    <chord unit="M"> 0.18994 </chord>
    <location name="AERORP" unit="M">
      <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z>
    </location>
    <location name="EYEPOINT" unit="M">
      <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z>
    </location>
    <location name="VRP" unit="M">
      <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z>
    </location>
  </metrics>

  <!-- negated_crossproduct_inertia="false": ixz is the product of inertia
       Jxz = integral(x z dm) itself, as the book gives it (body tensor
       element -Jxz). -->
  <mass_balance negated_crossproduct_inertia="false">
    <ixx unit="KG*M2"> 0.8244 </ixx>
    <iyy unit="KG*M2"> 1.135 </iyy>
    <izz unit="KG*M2"> 1.759 </izz>
    <ixz unit="KG*M2"> 0.1204 </ixz>
    <emptywt unit="KG"> 11.0 </emptywt>
    <location name="CG" unit="M">
      <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z>
    </location>
  </mass_balance>

  <!-- The aircraft is launched in the air; these skids only keep JSBSim's
       ground model well defined (and stop a crashed airframe sinking). -->
  <ground_reactions>
    <contact type="STRUCTURE" name="BELLY_SKID">
      <location unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> -0.15 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="NOSE">
      <location unit="M"> <x> -0.6 </x> <y> 0.0 </y> <z> -0.05 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 1000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 30 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="TAIL">
      <location unit="M"> <x> 1.0 </x> <y> 0.0 </y> <z> -0.05 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 1000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 30 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="LEFT_WINGTIP">
      <location unit="M"> <x> 0.0 </x> <y> -1.45 </y> <z> 0.0 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 500 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 15 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="RIGHT_WINGTIP">
      <location unit="M"> <x> 0.0 </x> <y> 1.45 </y> <z> 0.0 </z> </location>
      <static_friction> 0.8 </static_friction>
      <dynamic_friction> 0.5 </dynamic_friction>
      <spring_coeff unit="N/M"> 500 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 15 </damping_coeff>
    </contact>
  </ground_reactions>

  <!-- Pusher propeller on the thrust line through the CG, as in the book. -->
  <propulsion>
    <engine file="aerosonde_motor">
      <thruster file="aerosonde_prop">
        <location unit="M"> <x> 0.45 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
        <orient unit="DEG"> <roll> 0.0 </roll> <pitch> 0.0 </pitch> <yaw> 0.0 </yaw> </orient>
        <sense> 1 </sense>
        <p_factor> 0.0 </p_factor>
      </thruster>
    </engine>
  </propulsion>

  <!-- Normalised commands fcs/{aileron,elevator,rudder}-cmd-norm in [-1, 1]
       (plus JSBSim's fcs/{roll,pitch,yaw}-trim-cmd-norm, zero unless set)
       become deflections in rad through a servo model: travel
       limit, 25 ms lag, 300 deg/s rate limit. fcs/throttle-cmd-norm passes straight to
       the motor (JSBSim copies it to fcs/throttle-pos-norm). -->
  <flight_control name="aerosonde_fcs">
    <channel name="Pitch">
      <summer name="fcs/elevator-cmd-total-norm">
        <input> fcs/elevator-cmd-norm </input>
        <input> fcs/pitch-trim-cmd-norm </input>
        <clipto> <min> -1.0 </min> <max> 1.0 </max> </clipto>
      </summer>
      <pure_gain name="fcs/elevator-cmd-rad">
        <input> fcs/elevator-cmd-total-norm </input>
        <gain> 0.785398 </gain>
      </pure_gain>
      <actuator name="fcs/elevator-actuator">
        <input> fcs/elevator-cmd-rad </input>
        <lag> 40.0 </lag>
        <rate_limit> 5.236 </rate_limit>
        <clipto> <min> -0.785398 </min> <max> 0.785398 </max> </clipto>
        <output> fcs/elevator-pos-rad </output>
      </actuator>
      <pure_gain name="fcs/elevator-pos-norm-out">
        <input> fcs/elevator-pos-rad </input>
        <gain> 1.273240 </gain>
        <output> fcs/elevator-pos-norm </output>
      </pure_gain>
    </channel>

    <channel name="Roll">
      <summer name="fcs/aileron-cmd-total-norm">
        <input> fcs/aileron-cmd-norm </input>
        <input> fcs/roll-trim-cmd-norm </input>
        <clipto> <min> -1.0 </min> <max> 1.0 </max> </clipto>
      </summer>
      <pure_gain name="fcs/aileron-cmd-rad">
        <input> fcs/aileron-cmd-total-norm </input>
        <gain> 0.523599 </gain>
      </pure_gain>
      <actuator name="fcs/aileron-actuator">
        <input> fcs/aileron-cmd-rad </input>
        <lag> 40.0 </lag>
        <rate_limit> 5.236 </rate_limit>
        <clipto> <min> -0.523599 </min> <max> 0.523599 </max> </clipto>
        <output> fcs/aileron-pos-rad </output>
      </actuator>
      <pure_gain name="fcs/aileron-pos-norm">
        <input> fcs/aileron-pos-rad </input>
        <gain> 1.909859 </gain>
      </pure_gain>
    </channel>

    <channel name="Yaw">
      <summer name="fcs/rudder-cmd-total-norm">
        <input> fcs/rudder-cmd-norm </input>
        <input> fcs/yaw-trim-cmd-norm </input>
        <clipto> <min> -1.0 </min> <max> 1.0 </max> </clipto>
      </summer>
      <pure_gain name="fcs/rudder-cmd-rad">
        <input> fcs/rudder-cmd-total-norm </input>
        <gain> 0.523599 </gain>
      </pure_gain>
      <actuator name="fcs/rudder-actuator">
        <input> fcs/rudder-cmd-rad </input>
        <lag> 40.0 </lag>
        <rate_limit> 5.236 </rate_limit>
        <clipto> <min> -0.523599 </min> <max> 0.523599 </max> </clipto>
        <output> fcs/rudder-pos-rad </output>
      </actuator>
      <pure_gain name="fcs/rudder-pos-norm-out">
        <input> fcs/rudder-pos-rad </input>
        <gain> 1.909859 </gain>
        <output> fcs/rudder-pos-norm </output>
      </pure_gain>
    </channel>
  </flight_control>

  <!-- Book coefficients; hats are the non-dimensional rates
       p^ = p b / 2V, q^ = q c / 2V, r^ = r b / 2V (aero/bi2vel, aero/ci2vel),
       using air-relative rates. -->
  <aerodynamics>

    <axis name="LIFT">
      <function name="aero/force/lift_alpha">
        <description> Lift due to alpha, with stall (CL table) </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <table>
            <independentVar lookup="row"> aero/alpha-rad </independentVar>
            <tableData>
           -1.57080   -0.00000
           -1.39626   -0.33682
           -1.22173   -0.60402
           -1.04720   -0.75000
           -0.87266   -0.75441
           -0.69813   -0.63302
           -0.52360   -0.43304
           -0.50615   -0.41122
           -0.48869   -0.38938
           -0.47124   -0.36768
           -0.45379   -0.34634
           -0.43633   -0.32582
           -0.41888   -0.30702
           -0.40143   -0.29192
           -0.38397   -0.28484
           -0.36652   -0.29483
           -0.34907   -0.33931
           -0.33161   -0.44453
           -0.31416   -0.62747
           -0.29671   -0.85122
           -0.27925   -1.02509
           -0.26180   -1.09562
           -0.24435   -1.08093
           -0.22689   -1.01907
           -0.20944   -0.93576
           -0.19199   -0.84356
           -0.17453   -0.74783
           -0.13963   -0.55313
           -0.10472   -0.35746
           -0.06981   -0.16165
           -0.03491    0.03417
            0.00000    0.23000
            0.03491    0.42583
            0.06981    0.62165
            0.10472    0.81743
            0.13963    1.01298
            0.17453    1.20697
            0.18326    1.25462
            0.19199    1.30149
            0.20071    1.34714
            0.20944    1.39085
            0.21817    1.43152
            0.22689    1.46748
            0.23562    1.49622
            0.24435    1.51413
            0.25307    1.51623
            0.26180    1.49629
            0.27053    1.44757
            0.27925    1.36473
            0.28798    1.24681
            0.29671    1.10012
            0.30543    0.93845
            0.31416    0.77929
            0.32289    0.63790
            0.33161    0.52306
            0.34034    0.43663
            0.34907    0.37574
            0.35779    0.33549
            0.36652    0.31079
            0.37525    0.29729
            0.38397    0.29164
            0.39270    0.29139
            0.40143    0.29479
            0.41015    0.30067
            0.41888    0.30822
            0.43633    0.32632
            0.45379    0.34655
            0.47124    0.36777
            0.48869    0.38942
            0.50615    0.41123
            0.52360    0.43305
            0.69813    0.63302
            0.87266    0.75441
            1.04720    0.75000
            1.22173    0.60402
            1.39626    0.33682
            1.57080    0.00000
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/force/lift_q">
        <description> Lift due to pitch rate, CL_q = 7.95 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> aero/ci2vel </property>
          <property> velocities/q-aero-rad_sec </property>
          <value> 7.95 </value>
        </product>
      </function>
      <function name="aero/force/lift_elevator">
        <description> Lift due to elevator, CL_de = 0.13 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> fcs/elevator-pos-rad </property>
          <value> 0.13 </value>
        </product>
      </function>
    </axis>

    <axis name="DRAG">
      <function name="aero/force/drag_alpha">
        <description> Parabolic polar CDp + (CL0 + CLa alpha)^2 / (pi e AR) </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <table>
            <independentVar lookup="row"> aero/alpha-rad </independentVar>
            <tableData>
           -1.57080    1.75178
           -1.39626    1.38412
           -1.22173    1.06094
           -1.04720    0.78224
           -0.87266    0.54803
           -0.69813    0.35830
           -0.52360    0.21306
           -0.50615    0.20098
           -0.48869    0.18935
           -0.47124    0.17816
           -0.45379    0.16741
           -0.43633    0.15712
           -0.41888    0.14726
           -0.40143    0.13785
           -0.38397    0.12889
           -0.36652    0.12037
           -0.34907    0.11230
           -0.33161    0.10467
           -0.31416    0.09748
           -0.29671    0.09074
           -0.27925    0.08445
           -0.26180    0.07860
           -0.24435    0.07319
           -0.22689    0.06823
           -0.20944    0.06372
           -0.19199    0.05965
           -0.17453    0.05602
           -0.13963    0.05010
           -0.10472    0.04596
           -0.06981    0.04361
           -0.03491    0.04303
            0.00000    0.04423
            0.03491    0.04721
            0.06981    0.05197
            0.10472    0.05850
            0.13963    0.06682
            0.17453    0.07692
            0.18326    0.07972
            0.19199    0.08263
            0.20071    0.08566
            0.20944    0.08880
            0.21817    0.09204
            0.22689    0.09540
            0.23562    0.09887
            0.24435    0.10245
            0.25307    0.10614
            0.26180    0.10995
            0.27053    0.11386
            0.27925    0.11789
            0.28798    0.12202
            0.29671    0.12627
            0.30543    0.13063
            0.31416    0.13510
            0.32289    0.13968
            0.33161    0.14437
            0.34034    0.14918
            0.34907    0.15409
            0.35779    0.15912
            0.36652    0.16426
            0.37525    0.16951
            0.38397    0.17487
            0.39270    0.18034
            0.40143    0.18592
            0.41015    0.19161
            0.41888    0.19742
            0.43633    0.20936
            0.45379    0.22175
            0.47124    0.23458
            0.48869    0.24786
            0.50615    0.26159
            0.52360    0.27575
            0.69813    0.44190
            0.87266    0.65252
            1.04720    0.90764
            1.22173    1.20723
            1.39626    1.55131
            1.57080    1.93987
            </tableData>
          </table>
        </product>
      </function>
      <function name="aero/force/drag_elevator">
        <description> Drag due to elevator, CD_de = 0.0135 on |de| </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <abs> <property> fcs/elevator-pos-rad </property> </abs>
          <value> 0.0135 </value>
        </product>
      </function>
    </axis>

    <axis name="SIDE">
      <function name="aero/force/side_beta">
        <description> Side force due to beta, CY_b = -0.98 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> aero/beta-rad </property>
          <value> -0.98 </value>
        </product>
      </function>
      <function name="aero/force/side_aileron">
        <description> Side force due to aileron, CY_da = 0.075 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> fcs/aileron-pos-rad </property>
          <value> 0.075 </value>
        </product>
      </function>
      <function name="aero/force/side_rudder">
        <description> Side force due to rudder, CY_dr = 0.19 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> fcs/rudder-pos-rad </property>
          <value> 0.19 </value>
        </product>
      </function>
    </axis>

    <axis name="ROLL">
      <function name="aero/moment/roll_beta">
        <description> Cl_b = -0.13 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> aero/beta-rad </property>
          <value> -0.13 </value>
        </product>
      </function>
      <function name="aero/moment/roll_p">
        <description> Cl_p = -0.51 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> aero/bi2vel </property>
          <property> velocities/p-aero-rad_sec </property>
          <value> -0.51 </value>
        </product>
      </function>
      <function name="aero/moment/roll_r">
        <description> Cl_r = 0.25 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> aero/bi2vel </property>
          <property> velocities/r-aero-rad_sec </property>
          <value> 0.25 </value>
        </product>
      </function>
      <function name="aero/moment/roll_aileron">
        <description> Cl_da = 0.17 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> fcs/aileron-pos-rad </property>
          <value> 0.17 </value>
        </product>
      </function>
      <function name="aero/moment/roll_rudder">
        <description> Cl_dr = 0.0024 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> fcs/rudder-pos-rad </property>
          <value> 0.0024 </value>
        </product>
      </function>
    </axis>

    <axis name="PITCH">
      <function name="aero/moment/pitch_0">
        <description> Cm_0 = 0.0135 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/cbarw-ft </property>
          <value> 0.0135 </value>
        </product>
      </function>
      <function name="aero/moment/pitch_alpha">
        <description> Cm_a = -2.74 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/cbarw-ft </property>
          <property> aero/alpha-rad </property>
          <value> -2.74 </value>
        </product>
      </function>
      <function name="aero/moment/pitch_q">
        <description> Cm_q = -38.21 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/cbarw-ft </property>
          <property> aero/ci2vel </property>
          <property> velocities/q-aero-rad_sec </property>
          <value> -38.21 </value>
        </product>
      </function>
      <function name="aero/moment/pitch_elevator">
        <description> Cm_de = -0.99 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/cbarw-ft </property>
          <property> fcs/elevator-pos-rad </property>
          <value> -0.99 </value>
        </product>
      </function>
    </axis>

    <axis name="YAW">
      <function name="aero/moment/yaw_beta">
        <description> Cn_b = 0.073 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> aero/beta-rad </property>
          <value> 0.073 </value>
        </product>
      </function>
      <function name="aero/moment/yaw_p">
        <description> Cn_p = -0.069 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> aero/bi2vel </property>
          <property> velocities/p-aero-rad_sec </property>
          <value> -0.069 </value>
        </product>
      </function>
      <function name="aero/moment/yaw_r">
        <description> Cn_r = -0.095 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> aero/bi2vel </property>
          <property> velocities/r-aero-rad_sec </property>
          <value> -0.095 </value>
        </product>
      </function>
      <function name="aero/moment/yaw_aileron">
        <description> Cn_da = -0.011 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> fcs/aileron-pos-rad </property>
          <value> -0.011 </value>
        </product>
      </function>
      <function name="aero/moment/yaw_rudder">
        <description> Cn_dr = -0.069 </description>
        <product>
          <property> aero/qbar-psf </property>
          <property> metrics/Sw-sqft </property>
          <property> metrics/bw-ft </property>
          <property> fcs/rudder-pos-rad </property>
          <value> -0.069 </value>
        </product>
      </function>
    </axis>

  </aerodynamics>

</fdm_config>
