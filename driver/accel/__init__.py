"""manylights.accel."""
