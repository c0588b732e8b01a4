<?xml version="1.0"?>
<!--
  Fixed-pitch 20 in propeller of the Aerosonde model used by aerosonde_uav.

  Source: R. W. Beard and T. W. McLain, "Small Unmanned Aircraft: Theory and
  Practice", Princeton 2012, updated propulsion model (supplement, McLain,
  "Propeller thrust and torque model"): D = 20 in = 0.508 m and quadratic fits
  in the advance ratio J = V / (n D):
    C_T(J) = 0.09357 - 0.06044 J - 0.1079 J^2
    C_Q(J) = 0.005230 + 0.004970 J - 0.01664 J^2
  JSBSim wants the power coefficient, C_P = 2 pi C_Q. Tabulated 0 <= J <= 1.0
  (JSBSim clamps beyond the ends); thrust is zero at J ~ 0.69 and the
  propeller windmills past J ~ 0.73.

  The book gives no rotational inertia; 2.5e-3 kg m^2 is an estimate for a
  ~70 g 20 in propeller (1/12 m D^2 = 1.5e-3) plus spinner and the outrunner's
  rotor. It also sets the stiffness of JSBSim's explicit RPM integration: with
  the motor's torque slope KQ^2/R ~ 0.10 N m s/rad the RPM time constant is
  ~25 ms, which needs a physics rate of at least ~30 Hz.
-->
<propeller name="aerosonde_prop">
  <ixx unit="KG*M2"> 2.5e-3 </ixx>
  <diameter unit="IN"> 20 </diameter>
  <numblades> 2 </numblades>
  <constspeed> 0 </constspeed>

  <table name="C_THRUST" type="internal">
    <tableData>
        0.00   0.09357
        0.05   0.09028
        0.10   0.08645
        0.15   0.08208
        0.20   0.07717
        0.25   0.07172
        0.30   0.06573
        0.35   0.05920
        0.40   0.05213
        0.45   0.04452
        0.50   0.03638
        0.55   0.02769
        0.60   0.01846
        0.65   0.00870
        0.70  -0.00161
        0.75  -0.01245
        0.80  -0.02384
        0.85  -0.03576
        0.90  -0.04823
        0.95  -0.06123
        1.00  -0.07477
    </tableData>
  </table>

  <table name="C_POWER" type="internal">
    <tableData>
        0.00   0.03286
        0.05   0.03416
        0.10   0.03494
        0.15   0.03519
        0.20   0.03492
        0.25   0.03413
        0.30   0.03282
        0.35   0.03098
        0.40   0.02862
        0.45   0.02574
        0.50   0.02234
        0.55   0.01841
        0.60   0.01396
        0.65   0.00899
        0.70   0.00349
        0.75  -0.00253
        0.80  -0.00907
        0.85  -0.01613
        0.90  -0.02372
        0.95  -0.03183
        1.00  -0.04046
    </tableData>
  </table>
</propeller>
