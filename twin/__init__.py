"""The twin: scenarios (TOML), the closed loop SUMO -> radar model -> detector,
scoring, suites, sweeps, plots and the ``tunnel-twin`` command line."""
