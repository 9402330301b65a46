# The Table I run with a classical ICOV controller (P inner current, PR outer voltage).
name: grid_forming_classical_icov
description: >-
  The grid-forming Table I run with a classical ICOV controller designed directly from target
  bandwidths omega_i = 2 pi 2000 rad/s and omega_v = 2 pi 200 rad/s (the factor-of-ten rule).
plant:
  kind: grid_forming
  formulation: paper
  parameters: {}
controller:
  law: icov
  icov_omega_i: 12566.370614359172
  icov_omega_v: 1256.6370614359173
protection:
  over_current: 60.0
  over_voltage: 600.0
timeline:
  end_time: 0.5
  events:
    - {time: 0.0, signal: v_ref, amplitude: 150.0, frequency_hz: 60.0}
    - {time: 0.1, signal: v_ref, amplitude: 180.0, frequency_hz: 60.0}
    - {time: 0.2, signal: i_d, amplitude: 5.0, frequency_hz: 60.0}
metrics:
  reference: v_ref
  output: v
  tolerance: 0.02
