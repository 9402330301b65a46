# The paper's DC current control of an L filter, H-infinity with a first-order Ws1.
name: dc_l_filter_hinf_first_order
description: >-
  DC current control of an L filter: i_ref = 5 A, 10 A at 10 s, grid voltage 0 to 120 V at
  20 s, end at 30 s. Ws1 = (s/M_s + w_b)/(s + eps w_b) with w_b = 2 pi 100 rad/s, M_s = 2,
  eps = 1e-3; Wd = 1/Vac_max. The paper sets no Wu; SB10AD needs a nonzero one (D12 of full
  column rank); 1e-6 is used here (README: how it was chosen).
plant:
  kind: l_filter
  parameters: {}
controller:
  law: hinf
  sensitivity_weight: "(s/2+2*pi*100)/(s+1e-3*2*pi*100)"
  control_weight: "1e-6"
  disturbance_weight: "1/120"
  noise_weight: 0.0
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
