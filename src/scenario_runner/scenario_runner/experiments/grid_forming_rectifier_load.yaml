# The Table I references into the IEC 62040-3 reference non-linear load, case IV controller.
name: grid_forming_rectifier_load
description: >-
  Grid-forming voltage control with the IEC 62040-3 reference non-linear load (diode bridge,
  Rs, C_dc and R1, sized for 810 VA at 127.3 V rms, 60 Hz: the power of the 20 ohm load at
  180 V peak) in parallel with the 20 ohm linear load the controller is designed for:
  v* = 150 V peak at 60 Hz, 180 V at 0.1 s, end at 0.5 s (the references of Table I). H-infinity
  controller fed (v*-v, i, i_inv) with Table II case IV weights. The standard's test has the
  non-linear load alone; the linear load stays here because every experiment designs its
  controller at the plant section's values, and an open circuit has no admissible synthesis.
plant:
  kind: grid_forming
  formulation: physical
  parameters: {}
  nonlinear_load: iec62040_rectifier
  rectifier_rated_power: 810.0
  rectifier_rated_voltage_rms: 127.279
  rectifier_frequency_hz: 60.0
controller:
  law: hinf
  sensitivity_weight: "50/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)*(s^2+2*w_lc*s+w_lc^2)/(s^2+20*w_lc*s+w_lc^2)"
  control_weight: "0.01*(s/100+1)/(s/1e6+1)"
  disturbance_weight: "1/(s/3147+1)"
  noise_weight: 1.0e-5
protection:
  over_current: 60.0
  over_voltage: 600.0
timeline:
  end_time: 0.5
  events:
    - {time: 0.0, signal: v_ref, amplitude: 150.0, frequency_hz: 60.0}
    - {time: 0.1, signal: v_ref, amplitude: 180.0, frequency_hz: 60.0}
metrics:
  reference: v_ref
  output: v
  tolerance: 0.02
