"""shields stage."""
