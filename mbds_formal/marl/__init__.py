"""marl stage."""
