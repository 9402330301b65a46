# grid_forming_robust's references and controller, with load steps (issue 13 item 5).
name: grid_forming_load_steps
description: >-
  Grid-forming voltage control of the LC filter, Table I references (v* = 150 V peak at 60 Hz,
  180 V at 0.1 s, a 5 A peak load-current disturbance at 0.2 s, end at 0.5 s) with the 20 ohm
  load disconnected at 0.25 s, reconnected at 0.35 s and 5 ohm from 0.4 s.
  H-infinity controller synthesized in discrete time with the one-sample delay in the model, on
  the plant at its least damped load (open circuit), case IV's weights, sensor-noise weight
  1e-4 and an input multiplicative uncertainty weight Wdel = 3 (the loop's T_i bounded too).
plant:
  kind: grid_forming
  formulation: physical
  parameters: {}
controller:
  law: hinf
  synthesis_domain: discrete
  design_load_resistance: 1.0e+9
  sensitivity_weight: "50/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)*(s^2+2*w_lc*s+w_lc^2)/(s^2+20*w_lc*s+w_lc^2)"
  control_weight: "0.01*(s/100+1)/(s/1e6+1)"
  disturbance_weight: "1/(s/3147+1)"
  noise_weight: 1.0e-4
  uncertainty_weight: "3"
protection:
  over_current: 60.0
  over_voltage: 600.0
timeline:
  end_time: 0.5
  events:
    - {time: 0.0, signal: v_ref, amplitude: 150.0, frequency_hz: 60.0}
    - {time: 0.1, signal: v_ref, amplitude: 180.0, frequency_hz: 60.0}
    - {time: 0.2, signal: i_d, amplitude: 5.0, frequency_hz: 60.0}
    - {time: 0.25, parameter: load_conductance, value: 0.0}
    - {time: 0.35, parameter: load_conductance, value: 0.05}
    - {time: 0.4, parameter: load_conductance, value: 0.2}
metrics:
  reference: v_ref
  output: v
  tolerance: 0.02
