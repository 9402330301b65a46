# The paper's DC current control of an L filter, inverse-based PI at the same bandwidth.
name: dc_l_filter_pi
description: >-
  DC current control of an L filter with the inverse-based PI Gc = (w_bw/s) Gp^-1,
  w_bw = 2 pi 100 rad/s (the bandwidth of the H-infinity designs' Ws1): i_ref = 5 A, 10 A at
  10 s, grid voltage 0 to 120 V at 20 s, end at 30 s.
plant:
  kind: l_filter
  parameters: {}
controller:
  law: pi
  pi_bandwidth: 628.3185307179587
protection:
  # The inverse-based PI lets the current swing to about -61 A on the 120 V grid step (a
  # finding of this run); the limit sits above it so that all three designs can be compared.
  over_current: 150.0
  over_voltage: 600.0
timeline:
  end_time: 30.0
  events:
    - {time: 0.0, signal: i_ref, amplitude: 5.0}
    - {time: 10.0, signal: i_ref, amplitude: 10.0}
    - {time: 20.0, signal: v_ac, amplitude: 120.0}
metrics:
  reference: i_ref
  output: i
  tolerance: 0.02
