"""models stage: learned world models of the particle worlds, calibrated by split
conformal prediction (issue 14; ``docs/models.md``).

- :mod:`.collect`: random-action transitions from the real env, as ``.npz`` data sets
  (:func:`collect`, :func:`load_dataset`, :class:`Dataset`);
- :mod:`.world`: the encoder/dynamics/decoder interface and the MLP world model
  (:class:`WorldModel`, :class:`ModelConfig`), numpy predictions and sound interval
  bounds over boxes of velocities;
- :mod:`.train`: seeded training with early stopping, then calibration (:func:`train`);
- :mod:`.conformal`: split conformal calibration (:class:`Calibration`);
- :mod:`.files`: model files, a ``state_dict`` and a JSON sidecar
  (:class:`LearnedModel`, :func:`load_model`, :func:`check_compatible`).

torch (the ``learn`` extra) is imported by training, saving and loading only. Names are
imported on first use.
"""

from __future__ import annotations

from mbds_formal._lazy import lazy_exports

_EXPORTS: dict[str, tuple[str, str | None]] = {
    "Dataset": ("mbds_formal.models.collect", "Dataset"),
    "collect": ("mbds_formal.models.collect", "collect"),
    "load_dataset": ("mbds_formal.models.collect", "load_dataset"),
    "ModelConfig": ("mbds_formal.models.world", "ModelConfig"),
    "WorldModel": ("mbds_formal.models.world", "WorldModel"),
    "Calibration": ("mbds_formal.models.conformal", "Calibration"),
    "calibrate": ("mbds_formal.models.conformal", "calibrate"),
    "train": ("mbds_formal.models.train", "train"),
    "LearnedModel": ("mbds_formal.models.files", "LearnedModel"),
    "load_model": ("mbds_formal.models.files", "load_model"),
    "check_compatible": ("mbds_formal.models.files", "check_compatible"),
}
"""Public name -> (module, attribute)."""

__all__ = list(_EXPORTS)


__getattr__, __dir__ = lazy_exports("mbds_formal.models", _EXPORTS, globals())
