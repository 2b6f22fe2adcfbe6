"""games stage."""
