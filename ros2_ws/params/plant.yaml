# Parameters of the inverter_plant node (standard --params-file format): the fields of
# inverter_plant.config.PlantConfig with its defaults, then the node's own (a test checks both).
# The scenario node overwrites the PlantConfig values from the experiment file before each run;
# mode, deadline_policy, real_time_factor, controller_timeout, start_timeout and clock_period are
# only set here.
inverter_plant:
  ros__parameters:
    plant: grid_forming            # l_filter | lcl_grid_following | grid_forming
    formulation: physical          # physical | paper (grid_forming only)
    # Circuit values (SI); a missing value is the plant's default. For example:
    # plant_parameters:
    #   capacitance: 2.0e-5
    #   load_resistance: 20.0
    over_current: 60.0             # A
    over_voltage: 600.0            # V
    computation_delay_samples: 1
    implementation: averaged       # averaged | switched (sine-triangle PWM H-bridge from Vdc)
    modulation: bipolar            # switched: bipolar | unipolar
    switching_frequency_hz: 20000.0  # switched: carrier, an integer multiple of the rate
    nonlinear_load: none           # none | iec62040_rectifier (IEC 62040-3 reference load)
    rectifier_rated_power: 0.0     # VA, sizes the rectifier (required with it)
    rectifier_rated_voltage_rms: 0.0  # V rms (required with the rectifier)
    rectifier_frequency_hz: 60.0   # Hz of the sizing
    rectifier_substeps: 16         # exact sub-steps per control sample
    rectifier_diode_forward_voltage: 0.0  # V per diode (0: ideal)
    mode: lockstep                 # lockstep (deterministic) | free_running (watch live)
    deadline_policy: wait          # free_running, control late: wait (= lock-step) | hold (DSP-like)
    real_time_factor: 0.01         # free_running: simulated s per wall s
    controller_timeout: 2.0        # wall s without a control before the plant trips
    start_timeout: 15.0            # wall s to match the controller's topics before a run trips
    clock_period: 0.001            # simulated s between /clock messages
