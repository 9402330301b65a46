# Parameters of the scenario_runner node (standard --params-file format).
scenario_runner:
  ros__parameters:
    experiment: grid_forming_case_iv   # a shipped experiment's name, or a YAML file's path
    report_dir: ""                     # "": reports/<experiment>-<timestamp>
    run_timeout: 600.0                 # wall s for the run itself
    start_timeout: 120.0               # wall s to wait for the other nodes and the start
    synthesis_margin: 15.0             # wall s added to the experiment's synthesis_timeout
