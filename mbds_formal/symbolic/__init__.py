"""symbolic stage."""
