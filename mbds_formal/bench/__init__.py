"""Benchmarks run side by side with peer tools (``mbds bench``)."""
