"""manylights.lights."""
