"""manylights.renderer."""
