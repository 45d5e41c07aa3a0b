"""detector (to be built)."""
