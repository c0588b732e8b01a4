<?xml version="1.0"?>
<!--
  Brushless DC motor of the Aerosonde model used by aerosonde_uav.

  Source: R. W. Beard and T. W. McLain, "Small Unmanned Aircraft: Theory and
  Practice", Princeton University Press, 2012, with the updated propulsion
  model of the book's supplement (McLain, "Propeller thrust and torque model",
  uavbook supplement, and the book's Aerosonde parameter file):
    KV = 145 RPM/V, motor resistance R = 0.042 ohm, no-load current i0 = 1.5 A,
    12 LiPo cells at 3.7 V -> V_max = 44.4 V.
  JSBSim's brushless_dc_motor is the same three-constant (Drela) motor model:
    i = (V - RPM/KV) / R,  Q = (i - i0) / KV,  V = throttle * maxvolts.
-->
<brushless_dc_motor name="aerosonde_motor">
  <velocityconstant> 145.0 </velocityconstant>
  <coilresistance unit="OHMS"> 0.042 </coilresistance>
  <noloadcurrent unit="AMPERES"> 1.5 </noloadcurrent>
  <maxvolts unit="VOLTS"> 44.4 </maxvolts>
</brushless_dc_motor>
