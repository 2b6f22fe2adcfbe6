"""Model files: a calibrated world model as a ``state_dict`` and a JSON sidecar.

``save(path)`` writes two files:

- ``path`` (e.g. ``model.pt``): ``torch.save`` of a plain ``state_dict`` of float64
  tensors: ``encoder.mean``, ``encoder.std`` (2), ``decoder.mean``, ``decoder.std`` (4)
  and ``dynamics.<i>.weight`` / ``dynamics.<i>.bias`` per affine layer. It is read back
  with ``torch.load(..., weights_only=True)``, which unpickles tensors and containers
  only; nothing else is unpickled.
- ``path`` + ``.json`` (``model.pt.json``), the sidecar: ``format``
  (``mbds-world-model``), ``version`` (1), the weights file's name and SHA-256, the
  architecture (inputs, outputs, hidden widths, activation, number of actions), the
  training config and its seed, the env (task, agents, brake, the
  :class:`~mbds_formal.envs.particles.ParticlePhysics` constants), the training data's
  SHA-256 (:meth:`mbds_formal.models.collect.Dataset.sha256`), count and seed, the
  split sizes, the training summary (epochs, final losses), the calibration (delta,
  radius, scale, n, score quantile, min_gap) and the abstraction resolution asked for
  (``position_resolution``, ``velocity_resolution``, optionally
  ``velocity_rest_cells``).

Both are written atomically (:func:`mbds_formal.fileio.atomic_write`), weights first;
if the sidecar cannot be written the new weights are removed again. :func:`load_model`
refuses (:class:`~mbds_formal.errors.ModelError`, naming the file) a missing or
malformed sidecar, another format or version, a weights file that is missing, whose
SHA-256 differs from the sidecar's, that torch cannot read with ``weights_only=True``,
or whose tensors have other names or shapes than the architecture says.
:func:`check_compatible` refuses a model for another task, brake setting or physics.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mbds_formal.errors import ModelError
from mbds_formal.fileio import atomic_write
from mbds_formal.models.collect import physics_from_dict
from mbds_formal.models.conformal import Calibration
from mbds_formal.models.world import (
    OUTPUTS,
    Denormaliser,
    MLPDynamics,
    ModelConfig,
    Normaliser,
    WorldModel,
)

__all__ = [
    "LearnedModel",
    "load_model",
    "weights_sha256",
    "check_compatible",
    "sidecar_path",
    "import_torch",
    "MODEL_FORMAT",
]

MODEL_FORMAT = "mbds-world-model"
"""The sidecar's ``format`` field (version 1)."""

_META_KEYS = ("task", "agents", "brake", "physics", "resolution", "min_gap", "sizes")


def import_torch() -> Any:
    """``torch``, or a :class:`ModelError` saying how to install it."""
    try:
        import torch
    except ImportError:
        raise ModelError(
            "learned world models need torch: pip install 'mbds-formal[learn]' (torch==2.13.0)"
        ) from None
    return torch


def sidecar_path(path: str | Path) -> Path:
    """The sidecar of a weights file: ``model.pt`` -> ``model.pt.json``."""
    p = Path(path)
    return p.with_suffix(p.suffix + ".json")


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _brake_words(brake: bool) -> str:
    return "with the brake" if brake else "without the brake"


@dataclass
class LearnedModel:
    """A world model and its calibration.

    Attributes:
        model: the :class:`~mbds_formal.models.world.WorldModel`.
        calibration: its :class:`~mbds_formal.models.conformal.Calibration`.
        path: the weights file it was loaded from or saved to (``None``: in memory).
    """

    model: WorldModel
    calibration: Calibration
    path: Path | None = None

    @property
    def meta(self) -> dict[str, Any]:
        return self.model.meta

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else "the model"

    def state_dict(self) -> dict[str, Any]:
        """The plain ``state_dict`` (float64 tensors) :meth:`save` writes."""
        torch = import_torch()
        m = self.model
        sd = {
            "encoder.mean": m.encoder.mean,
            "encoder.std": m.encoder.std,
            "decoder.mean": m.decoder.mean,
            "decoder.std": m.decoder.std,
        }
        for i, (w, b) in enumerate(m.dynamics.layers):
            sd[f"dynamics.{i}.weight"] = w
            sd[f"dynamics.{i}.bias"] = b
        return {k: torch.from_numpy(np.array(v, dtype=np.float64)) for k, v in sd.items()}

    def sidecar(self, weights_name: str, weights_sha256: str) -> dict[str, Any]:
        m = self.model
        meta = m.meta
        return {
            "format": MODEL_FORMAT,
            "version": 1,
            "weights": {"file": weights_name, "sha256": weights_sha256},
            "architecture": {
                "kind": "mlp",
                "inputs": ["vx", "vy", f"onehot(a) x {m.n_actions}"],
                "outputs": list(OUTPUTS),
                "hidden": list(m.hidden),
                "activation": "relu",
                "n_actions": m.n_actions,
                "encoder": "standardise (training mean, std)",
                "decoder": "de-standardise (training mean, std)",
            },
            "config": m.config.to_json(),
            "seed": m.config.seed,
            "env": {k: meta.get(k) for k in ("task", "agents", "brake", "physics")},
            "data": {
                "sha256": meta.get("data_sha256"),
                "count": meta.get("data_count"),
                "seed": meta.get("data_seed"),
            },
            "sizes": meta.get("sizes"),
            "training": meta.get("training"),
            "min_gap": meta.get("min_gap"),
            "calibration": self.calibration.to_json(),
            "resolution": meta.get("resolution"),
        }

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (weights) and its sidecar (module docstring); returns ``path``.

        Raises:
            ModelError: torch missing; ``path`` or its sidecar is a folder; the model's
                meta lacks the env description.
            OSError: a file cannot be written (naming it).
        """
        torch = import_torch()
        out = Path(path)
        side = sidecar_path(out)
        for p in (out, side):
            if p.is_dir():
                raise ModelError("is a folder: give a file name for the model", file=str(p))
        missing = [k for k in _META_KEYS if k not in self.model.meta]
        if missing:
            raise ModelError(f"the model's meta lacks {', '.join(missing)}: train it with train()")
        buf = io.BytesIO()
        torch.save(self.state_dict(), buf)
        data = buf.getvalue()
        text = json.dumps(self.sidecar(out.name, _sha256(data)), indent=2) + "\n"
        atomic_write(data, out)
        try:
            atomic_write(text, side)
        except BaseException:
            out.unlink(missing_ok=True)
            raise
        self.path = out
        return out


def _read_sidecar(side: Path) -> dict[str, Any]:
    file = str(side)
    if side.is_dir():
        raise ModelError("is a folder, not a model sidecar", file=file)
    try:
        text = side.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ModelError(
            "missing: a model file needs its JSON sidecar beside it (save the model again)",
            file=file,
        ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ModelError(f"cannot read the model sidecar: {e}", file=file) from None
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as e:
        raise ModelError(
            f"malformed model sidecar ({e.msg}): train the model again",
            file=file,
            line=e.lineno,
            column=e.colno,
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        raise ModelError(f"not a {MODEL_FORMAT} sidecar (no such 'format' field)", file=file)
    if meta.get("version") != 1:
        raise ModelError(
            f"model sidecar version {meta.get('version')!r}: this code reads 1 (train again)",
            file=file,
        )
    need = ("weights", "architecture", "config", "env", "data", "calibration", "resolution")
    missing = [k for k in need if k not in meta]
    if missing:
        raise ModelError(f"the model sidecar lacks {', '.join(missing)}", file=file)
    return meta


def _field(obj: Any, key: str, kind: type | tuple[type, ...], file: str, where: str) -> Any:
    if not isinstance(obj, dict) or key not in obj:
        raise ModelError(f"the model sidecar lacks {where}.{key}", file=file)
    v = obj[key]
    if isinstance(v, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise ModelError(f"{where}.{key} has the wrong type", file=file)
    if not isinstance(v, kind):
        raise ModelError(f"{where}.{key} has the wrong type", file=file)
    return v


def weights_sha256(path: str | Path) -> str:
    """The SHA-256 of a model's weights, as its sidecar records it (:func:`load_model`
    checks the weights against it).

    Raises:
        ModelError: a missing or malformed sidecar (naming it).
    """
    meta = _read_sidecar(sidecar_path(Path(path)))
    return str(_field(meta["weights"], "sha256", str, str(sidecar_path(Path(path))), "weights"))


def load_model(path: str | Path) -> LearnedModel:
    """Read a model written by :meth:`LearnedModel.save` (module docstring).

    Raises:
        ModelError: torch missing, or (naming the file) a missing, malformed, changed or
            mismatched weights file or sidecar.
    """
    torch = import_torch()
    wpath = Path(path)
    side = sidecar_path(wpath)
    sfile, wfile = str(side), str(wpath)
    if wpath.is_dir():
        raise ModelError("is a folder, not a model file", file=wfile)
    if not wpath.is_file():
        raise ModelError(
            "no such model file (train one: mbds model train DATA -o FILE)", file=wfile
        )
    meta = _read_sidecar(side)
    weights = meta["weights"]
    digest = _field(weights, "sha256", str, sfile, "weights")
    arch = meta["architecture"]
    n_act = _field(arch, "n_actions", int, sfile, "architecture")
    hidden = _field(arch, "hidden", list, sfile, "architecture")
    if (
        n_act not in (5, 6)
        or not hidden
        or not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden)
    ):
        raise ModelError("architecture: n_actions must be 5 or 6, hidden widths >= 1", file=sfile)
    config = ModelConfig.from_json(meta["config"], sfile)
    if list(config.hidden) != hidden:
        raise ModelError(
            f"architecture.hidden {hidden} differs from config.hidden {list(config.hidden)}",
            file=sfile,
        )
    env = meta["env"]
    task = _field(env, "task", str, sfile, "env")
    brake = _field(env, "brake", bool, sfile, "env")
    agents = _field(env, "agents", int, sfile, "env")
    physics_from_dict(_field(env, "physics", dict, sfile, "env"), sfile)
    if (n_act == 6) != brake:
        raise ModelError(f"{n_act} actions {_brake_words(brake)}: inconsistent", file=sfile)
    resolution = meta["resolution"]
    sizes = {"position_resolution", "velocity_resolution"}
    if (
        not isinstance(resolution, dict)
        or not sizes <= set(resolution) <= sizes | {"velocity_rest_cells"}
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0
            for v in resolution.values()
        )
        or not (
            isinstance(rest := resolution.get("velocity_rest_cells", 1), int) and 1 <= rest <= 30
        )
    ):
        raise ModelError(
            "'resolution' must give position_resolution and velocity_resolution > 0, and "
            "optionally velocity_rest_cells, an integer in 1..30",
            file=sfile,
        )
    calibration = Calibration.from_json(meta["calibration"], sfile)
    if calibration.radius.shape != (len(OUTPUTS),):
        raise ModelError(f"the calibration radius must have {len(OUTPUTS)} entries", file=sfile)
    data = meta["data"] if isinstance(meta["data"], dict) else {}
    try:
        raw_bytes = wpath.read_bytes()
    except OSError as e:
        raise ModelError(f"cannot read the weights: {e.strerror or e}", file=wfile) from None
    if _sha256(raw_bytes) != digest:
        raise ModelError(
            f"SHA-256 differs from the one {side.name} records: the weights were changed or "
            "replaced after they were saved; refusing them (train or save the model again)",
            file=wfile,
        )
    try:
        sd = torch.load(io.BytesIO(raw_bytes), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 (torch raises many kinds on a bad file)
        raise ModelError(f"not a readable weights file ({type(e).__name__})", file=wfile) from None
    widths = [2 + n_act, *hidden, len(OUTPUTS)]
    want: dict[str, tuple[int, ...]] = {
        "encoder.mean": (2,),
        "encoder.std": (2,),
        "decoder.mean": (4,),
        "decoder.std": (4,),
    }
    for i in range(len(widths) - 1):
        want[f"dynamics.{i}.weight"] = (widths[i + 1], widths[i])
        want[f"dynamics.{i}.bias"] = (widths[i + 1],)
    if not isinstance(sd, dict) or set(sd) != set(want):
        names = sorted(map(str, sd)) if isinstance(sd, dict) else type(sd).__name__
        raise ModelError(
            f"the weights do not fit the architecture: tensors {names}, expected {sorted(want)}",
            file=wfile,
        )
    arrays: dict[str, np.ndarray] = {}
    for k, shape in want.items():
        t = sd[k]
        if not isinstance(t, torch.Tensor) or tuple(t.shape) != shape:
            got = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
            raise ModelError(
                f"tensor {k} has shape {got}, the architecture says {shape}", file=wfile
            )
        a = t.detach().cpu().double().numpy().copy()
        if not np.all(np.isfinite(a)):
            raise ModelError(f"tensor {k} is not finite", file=wfile)
        arrays[k] = a
    try:
        enc = Normaliser(arrays["encoder.mean"], arrays["encoder.std"])
        dec = Denormaliser(arrays["decoder.mean"], arrays["decoder.std"])
        dyn = MLPDynamics(
            tuple(
                (arrays[f"dynamics.{i}.weight"], arrays[f"dynamics.{i}.bias"])
                for i in range(len(widths) - 1)
            ),
            n_act,
        )
        model_meta = {
            "task": task,
            "agents": agents,
            "brake": brake,
            "physics": env["physics"],
            "data_sha256": data.get("sha256"),
            "data_count": data.get("count"),
            "data_seed": data.get("seed"),
            "resolution": dict(resolution),
            "min_gap": meta.get("min_gap"),
            "sizes": meta.get("sizes"),
            "training": meta.get("training"),
        }
        model = WorldModel(enc, dyn, dec, config=config, n_actions=n_act, meta=model_meta)
    except ModelError as e:
        raise ModelError(e.message, file=wfile) from None
    return LearnedModel(model, calibration, wpath)


def check_compatible(
    model: LearnedModel,
    *,
    task: str,
    brake: bool,
    physics: Any,
    agents: int | None = None,
    resolution: dict[str, float] | None = None,
) -> None:
    """Refuse a model for another env than ``task`` / ``brake`` / ``physics`` (a
    :class:`~mbds_formal.envs.particles.ParticlePhysics` or its dict; every constant but
    ``n_colliders``, which depends on the number of agents, is compared). With ``agents``
    or ``resolution`` given, those must match too.

    Raises:
        ModelError: naming the model file and what differs, with what to do.
    """
    meta = model.meta
    name = model.name
    retrain = (
        f"collect and train again: mbds model collect --env {task} --agents N"
        f"{'' if brake else ' --no-brake'} -o data.npz; mbds model train data.npz -o model.pt"
    )
    if meta.get("task") != task or bool(meta.get("brake")) != bool(brake):
        raise ModelError(
            f"{name} was trained on {meta.get('task')} {_brake_words(bool(meta.get('brake')))}; "
            f"this env is {task} {_brake_words(brake)}: {retrain}"
        )
    if dataclasses.is_dataclass(physics) and not isinstance(physics, type):
        want = dataclasses.asdict(physics)
    else:
        want = dict(physics)
    have = dict(meta.get("physics") or {})
    diff = [
        f"{k} {have.get(k)!r} (model) vs {want.get(k)!r} (env)"
        for k in sorted(set(want) | set(have))
        if k != "n_colliders" and have.get(k) != want.get(k)
    ]
    if diff:
        raise ModelError(f"{name} was trained with other physics: {'; '.join(diff)}: {retrain}")
    if agents is not None and meta.get("agents") != agents:
        raise ModelError(
            f"{name} was trained and calibrated with {meta.get('agents')} agents, not {agents} "
            f"(contact statistics depend on N): {retrain.replace('N', str(agents), 1)}"
        )
    if resolution is not None and dict(meta.get("resolution") or {}) != dict(resolution):
        raise ModelError(
            f"{name} was made for the resolution {meta.get('resolution')}, not {resolution}: "
            "train it again with --position-resolution and --velocity-resolution"
        )
