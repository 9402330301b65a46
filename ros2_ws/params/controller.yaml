# Parameters of the hinf_controller node (standard --params-file format): the fields of
# hinf_controller.config.ControllerConfig, with its defaults (the paper's grid-forming Table II
# case IV). The scenario node overwrites them from the experiment file before each run.
hinf_controller:
  ros__parameters:
    law: hinf                      # hinf | icov | pi
    plant: grid_forming
    formulation: physical
    # Circuit values of the plant the design is for (SI); a missing value is the default.
    # plant_parameters:
    #   capacitance: 2.0e-5
    sensitivity_weight: "50/(s/1e3+1)*(s^2+2*w_r*s+w_r^2)/(s^2+0.002*w_r*s+w_r^2)*(s^2+2*w_lc*s+w_lc^2)/(s^2+20*w_lc*s+w_lc^2)"
    control_weight: "0.01*(s/100+1)/(s/1e6+1)"
    disturbance_weight: "1/(s/3147+1)"
    noise_weight: 1.0e-5
    gamma_backoff: 1.01
    gamma_search_start: 0.0        # where the gamma search starts (a sweep's neighbour's gamma); 0: cold
    synthesis_domain: continuous   # continuous (discretized afterwards) | discrete (SB10DD, delay in the model)
    synthesis_timeout: 120.0       # s
    discretization: tustin         # tustin | zoh
    reduction_order: 0             # 0: full order
    fast_mode_limit: 0.0           # rad/s; 0: the sampling frequency
    computation_delay_samples: 1
    design_load_resistance: 0.0    # ohm the discrete synthesis designs for (1e9: open circuit); 0: the plant's load
    uncertainty_weight: ""         # Wdel, input multiplicative uncertainty weight of the discrete synthesis; empty: none
    pi_bandwidth: 628.3185307179587
    icov_omega_i: 12566.370614359172
    icov_omega_v: 1256.6370614359173
    icov_gains: ""                 # law icov: tuned gains "name=value, ..." (structured_icov); empty: from the bandwidths
    operating_set:                 # what the robustness analysis covers (OperatingSet)
      inverter_inductance_tolerance: 0.2   # relative, L_i
      capacitance_tolerance: 0.2           # relative, C
      grid_inductance_tolerance: 0.5       # relative, L_g
      resistance_tolerance: 0.0            # relative, R_i and R_g
      load_conductance_min: 0.0            # S (0: open circuit)
      load_conductance_max: 0.2            # S (5 ohm)
      delay_samples_min: 1
      delay_samples_max: 1
    synthesize_on_start: true
