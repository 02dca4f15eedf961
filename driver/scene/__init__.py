"""manylights.scene."""
