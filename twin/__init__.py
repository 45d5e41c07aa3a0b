"""twin (to be built)."""
