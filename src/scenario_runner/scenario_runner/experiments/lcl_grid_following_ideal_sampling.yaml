# The LCL run with no computation delay: the control computed from sample k acts at once, as
# in the paper's continuous-time simulation. With the one-sample delay of a real DSP
# (lcl_grid_following) the same controller destabilizes the loop.
name: lcl_grid_following_ideal_sampling
description: >-
  Grid current control through an LCL filter: i_ref = 5 A peak at 60 Hz, 10 A peak at 0.5 s,
  grid voltage 0 to 120 V peak at 1.0 s, end at 1.5 s. Ws1 has resonant peaks at 60 Hz and at
  the LCL resonance (active damping).
plant:
  kind: lcl_grid_following
  parameters: {}
controller:
  law: hinf
  sensitivity_weight: "100/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)*(s^2+2*w_res*s+w_res^2)/(s^2+0.002*w_res*s+w_res^2)"
  control_weight: "0.01*(s/1e3+1)/(s/1e7+1)"
  disturbance_weight: "1/120"
  noise_weight: 0.0
  computation_delay_samples: 0
protection:
  over_current: 60.0
  over_voltage: 600.0
timeline:
  end_time: 1.5
  events:
    - {time: 0.0, signal: i_ref, amplitude: 5.0, frequency_hz: 60.0}
    - {time: 0.5, signal: i_ref, amplitude: 10.0, frequency_hz: 60.0}
    - {time: 1.0, signal: v_g, amplitude: 120.0, frequency_hz: 60.0}
metrics:
  reference: i_ref
  output: i_g
  tolerance: 0.02
