"""Sub-commands of the ``mbds`` CLI, one module each (``add_parser``, ``run``)."""
