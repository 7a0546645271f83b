"""Figures of a run: metrics, the evaluation tables and the tune step."""
