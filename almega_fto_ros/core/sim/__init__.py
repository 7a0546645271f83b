"""The simulated arm: the plant, the integrator of eq. (1), disturbances and contacts."""
