"""The effort controller: tracking, trajectories and the reaction to a collision."""
