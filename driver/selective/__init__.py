"""manylights.selective."""
