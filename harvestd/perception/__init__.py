"""Apple detection and localisation: pure functions and small classes over arrays."""
