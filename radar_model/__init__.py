"""radar_model (to be built)."""
