"""manylights.render."""
