"""The virtual test-bed: simulated Pioneer 3-DX robots (kinematic and MuJoCo backends)."""
