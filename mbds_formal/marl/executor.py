"""Sweeps of independent runs: in this process, in local worker processes, or on Ray.

A *sweep* is three things, none of them tied to one experiment:

- a list of run configurations (frozen dataclasses);
- a top-level run function, ``run(config) -> result`` (module level, so that a worker
  process or a Ray worker can import it by name);
- a :class:`RecordCodec`: the results schema (name/version), the configuration as JSON
  and back, and the result as JSON and back.

:func:`run_sweep` runs every configuration on an :class:`Executor` and writes one record
per run, as each finishes, to ``DIR/runs/<run-id>.json`` (atomically:
:func:`mbds_formal.fileio.atomic_write`), so that a sweep can be stopped at any time.

Run ids (:func:`run_id`): the first 16 hex digits of the SHA-256 of the canonical JSON
(sorted keys, no spaces) of ``{"schema": <results schema>, "config": <the run's full
configuration>}``: changing any setting, or the results schema, gives a new run.

Records (schema :data:`RECORD_SCHEMA`): ``run_id``, ``results_schema``, ``config``,
``status`` (``ok`` or ``failed``), ``seconds`` (the run's wall time in its worker), and
either ``result`` (the codec's JSON) or ``error`` (``type``, ``message``, ``traceback``).
:func:`read_record` checks all of it (the schema, the id against the configuration's
hash, the result against the codec); :func:`load_records` reads a folder's records.

Folders. A folder's ``runs/`` holds the runs of one sweep (or of a part of it):

- without ``resume``, a folder whose ``runs/`` already holds records is refused (one
  line naming ``--resume``), so that no finished run is overwritten by accident;
- with ``resume``, a run whose record is complete and valid is not run again (it counts
  as *resumed*); a corrupt or partial record is run again (the report says so), and so is
  a run recorded as failed; a record of a run that is not in this sweep (other settings)
  is refused, naming one, because its results would mix with this sweep's.

Faults. A run that *raises* is caught in its worker and comes back as a failed
:class:`Outcome` (the configuration, the error's type and message); the sweep goes on.
A worker that *dies* (the process is killed, a node is lost) is retried: by Ray
(``max_retries``), or by the local executor, which starts a new pool of worker
processes (at most ``max_retries`` times; after that the runs still to do fail with
the reason). No run is dropped: every configuration ends as a result or a failure.

Executors (:class:`Executor`): ``local`` runs in this process (``jobs`` 1) or in
``jobs`` worker processes; ``ray`` runs each configuration as one Ray task with
``cpus_per_run`` CPUs, on a Ray that is already initialised in this process, on the
cluster at ``address`` (``auto``: the one ``ray start`` started, or ``RAY_ADDRESS``), or
on a local Ray started with the machine's cores (and shut down after). Ray is an
optional extra (``pip install 'mbds-formal[ray]'``) imported only here, only when asked
for. An address is probed with a TCP connect (:data:`PROBE_SECONDS`) before Ray is
asked to connect, so that a wrong address fails in seconds, not after Ray's own long
retries.

Test hook (not a feature): with the environment variable ``MBDS_TEST_CRASH_ONCE`` set
to a folder, the first run *in a worker process* (never in the driver) that finds no
file ``crashed`` there creates it and exits the process at once (``os._exit(1)``), so
that tests can watch a worker die and the run be retried.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

from mbds_formal.errors import ExperimentError, FormatError
from mbds_formal.fileio import atomic_write, read_json

__all__ = [
    "CRASH_HOOK",
    "EXECUTORS",
    "MAX_RETRIES",
    "PROBE_SECONDS",
    "RAY_INSTALL",
    "RECORD_SCHEMA",
    "Executor",
    "Outcome",
    "RecordCodec",
    "RunBar",
    "SweepReport",
    "check_folder",
    "load_records",
    "read_record",
    "records_schema",
    "resolve_address",
    "run_id",
    "run_sweep",
]

C = TypeVar("C")
R = TypeVar("R")

RECORD_SCHEMA = "mbds-run/1"
EXECUTORS = ("local", "ray")
MAX_RETRIES = 3
"""How often a run whose worker died is started again (Ray's ``max_retries``)."""
PROBE_SECONDS = 3.0
"""How long the TCP probe of a cluster address waits before it calls it unreachable."""
RAY_INSTALL = "pip install 'mbds-formal[ray]'"
CRASH_HOOK = "MBDS_TEST_CRASH_ONCE"
RUNS = "runs"


# ---------------------------------------------------------------- records
@dataclass(frozen=True)
class RecordCodec(Generic[C, R]):
    """How one experiment's runs become records and back.

    Attributes:
        schema: the results schema, name and version (``mbds-experiment/3``): part of
            every run id, and checked when a record is read.
        config_to_json: the run's full configuration as a JSON object.
        config_from_json: its inverse; raises ``KeyError``, ``TypeError`` or
            ``ValueError`` (or a :class:`FormatError`) on a bad document.
        result_to_json: a finished run's result as a JSON object.
        result_from_json: its inverse, given the configuration; raises as above.
        label: a short name of a run for messages (``ISR cq+ds seed 3``).
        order: a sort key of configurations (records read back come in this order).
    """

    schema: str
    config_to_json: Callable[[C], dict[str, Any]]
    config_from_json: Callable[[dict[str, Any]], C]
    result_to_json: Callable[[R], dict[str, Any]]
    result_from_json: Callable[[dict[str, Any], C], R]
    label: Callable[[C], str] = str
    order: Callable[[C], Any] | None = None


def _canonical(doc: Any) -> str:
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False)


def run_id(codec: RecordCodec[C, Any], config: C) -> str:
    """The run's id: 16 hex digits of the SHA-256 of its canonical JSON and the schema."""
    doc = {"schema": codec.schema, "config": codec.config_to_json(config)}
    return hashlib.sha256(_canonical(doc).encode("utf-8")).hexdigest()[:16]


@dataclass
class Outcome(Generic[C, R]):
    """How one run of a sweep ended.

    Attributes:
        index: its place in the sweep's list of configurations.
        config: its configuration.
        run_id: :func:`run_id`.
        result: the result, or ``None`` for a failed run.
        error_type: the class name of what the run raised (or why its worker died).
        error: the message.
        traceback: the traceback of a raised error, for the record (not printed).
        seconds: the run's wall time in its worker.
        resumed: read back from its record (``resume``), not run now.
    """

    index: int
    config: C
    run_id: str
    result: R | None = None
    error_type: str = ""
    error: str = ""
    traceback: str = ""
    seconds: float = 0.0
    resumed: bool = False

    @property
    def failed(self) -> bool:
        return self.result is None

    def error_json(self) -> dict[str, str]:
        return {"type": self.error_type, "message": self.error, "traceback": self.traceback}


def _record_json(codec: RecordCodec[C, R], o: Outcome[C, R], executor: str) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "schema": RECORD_SCHEMA,
        "results_schema": codec.schema,
        "run_id": o.run_id,
        "config": codec.config_to_json(o.config),
        "status": "failed" if o.failed else "ok",
        "seconds": o.seconds,
        "executor": executor,
    }
    if o.failed:
        doc["error"] = o.error_json()
    else:
        doc["result"] = codec.result_to_json(o.result)  # type: ignore[arg-type]
    return doc


def _write_record(folder: Path, codec: RecordCodec[C, R], o: Outcome[C, R], ex: str) -> None:
    text = json.dumps(_record_json(codec, o, ex), indent=1, default=_json_default) + "\n"
    atomic_write(text, folder / RUNS / f"{o.run_id}.json")


def _json_default(x: Any) -> Any:
    if isinstance(x, tuple):
        return list(x)
    try:  # numpy scalars
        return x.item()
    except AttributeError:
        raise TypeError(f"{type(x).__name__} is not JSON serializable") from None


def read_record(path: Path, codec: RecordCodec[C, R]) -> Outcome[C, R]:
    """A record written by :func:`run_sweep`, checked whole: its schema and results
    schema, its id (the file's name and the hash of its configuration), its status and
    its result (:attr:`RecordCodec.result_from_json`). ``index`` is ``-1``.

    Raises:
        FormatError: naming the file and what is wrong (a truncated file, another
            schema, an id that is not its configuration's, a result the codec refuses).
    """
    file = str(path)
    doc = read_json(path, "the run record")
    if not isinstance(doc, dict) or doc.get("schema") != RECORD_SCHEMA:
        raise FormatError(f"not a run record (schema {RECORD_SCHEMA!r})", file=file)
    if doc.get("results_schema") != codec.schema:
        raise FormatError(
            f"a run of schema {doc.get('results_schema')!r}, not {codec.schema!r}", file=file
        )
    try:
        cfg = codec.config_from_json(dict(doc["config"]))
        rid = run_id(codec, cfg)
        if doc["run_id"] != rid or path.stem != rid:
            raise FormatError(
                f"the record's id {doc['run_id']!r} is not its configuration's ({rid})", file=file
            )
        seconds = float(doc["seconds"])
        if doc["status"] == "ok":
            result = _decode(codec, doc["result"], cfg, file)
            return Outcome(-1, cfg, rid, result, seconds=seconds, resumed=True)
        if doc["status"] == "failed":
            err = doc["error"]
            return Outcome(
                -1,
                cfg,
                rid,
                None,
                str(err["type"]),
                str(err["message"]),
                str(err.get("traceback", "")),
                seconds,
                resumed=True,
            )
        raise FormatError(f"status {doc['status']!r} is neither 'ok' nor 'failed'", file=file)
    except FormatError as e:
        if e.file == file:
            raise
        raise FormatError(f"a bad configuration ({e.message})", file=file) from None
    except KeyError as e:
        raise FormatError(f"missing field {e.args[0]!r} (a partial record?)", file=file) from None
    except (TypeError, ValueError, AttributeError, IndexError) as e:
        raise FormatError(f"a field has the wrong type ({e})", file=file) from None


def _decode(codec: RecordCodec[C, R], doc: Any, cfg: C, file: str) -> R:
    """The record's result, or a :class:`FormatError` saying what is wrong with it."""
    try:
        if not isinstance(doc, dict):
            raise TypeError(f"expected an object, found {type(doc).__name__}")
        return codec.result_from_json(doc, cfg)
    except FormatError as e:
        why = e.message
    except KeyError as e:
        why = f"missing field {e.args[0]!r}"
    except (TypeError, ValueError, AttributeError, IndexError) as e:
        why = str(e)
    raise FormatError(f"a bad result ({why}; a partial record?)", file=file)


def _record_files(folder: Path) -> list[Path]:
    runs = Path(folder) / RUNS
    return sorted(runs.glob("*.json")) if runs.is_dir() else []


def load_records(folder: Path, codec: RecordCodec[C, R]) -> tuple[list[Outcome[C, R]], list[str]]:
    """Every record in ``folder/runs``: (the readable ones, in the codec's order; one line
    per unreadable one, ``file: why``)."""
    out: list[Outcome[C, R]] = []
    bad: list[str] = []
    for p in _record_files(folder):
        try:
            out.append(read_record(p, codec))
        except FormatError as e:
            bad.append(str(e))
    if codec.order is not None:
        key = codec.order
        out.sort(key=lambda o: key(o.config))
    for i, o in enumerate(out):
        o.index = i
    return out, bad


def records_schema(folder: Path) -> str | None:
    """The results schema of the first readable record in ``folder/runs`` (``None``: none)."""
    for p in _record_files(folder):
        try:
            doc = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(doc, dict) and doc.get("schema") == RECORD_SCHEMA:
            found = doc.get("results_schema")
            if isinstance(found, str):
                return found
    return None


# ---------------------------------------------------------------- the folder
@dataclass
class _Plan(Generic[C, R]):
    todo: list[int]
    resumed: list[Outcome[C, R]]
    recomputed: list[str]


def check_folder(folder: Path) -> None:
    """Refuse an output folder that is a file (or whose ``runs`` is a file).

    Raises:
        ExperimentError: one line, naming the path and what to do.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ExperimentError(f"{folder} exists and is not a folder: choose another -o/--output")
    runs = folder / RUNS
    if runs.exists() and not runs.is_dir():
        raise ExperimentError(
            f"{runs} exists and is not a folder: a results folder keeps its run records there;"
            " choose another -o/--output"
        )


def _foreign(p: Path, codec: RecordCodec[C, R], configs: Sequence[C]) -> str:
    """What a record of another sweep is: ``ISR cq seed 0 with episodes 3, not 4``."""
    try:
        other = read_record(p, codec).config
    except FormatError as e:
        return f"not a record of this sweep ({e.message})"
    name = codec.label(other)
    mine = next((c for c in configs if codec.label(c) == name), None)
    if mine is None:
        return f"{name}, a run this sweep does not have"
    a, b = codec.config_to_json(other), codec.config_to_json(mine)
    diff = [
        f"{k} {a.get(k)!r}, not {b.get(k)!r}"
        for k in sorted(set(a) | set(b))
        if a.get(k) != b.get(k)
    ]
    return f"{name} with other settings ({'; '.join(diff[:3]) or 'another results schema'})"


def _plan(
    folder: Path, codec: RecordCodec[C, R], configs: Sequence[C], ids: Sequence[str], resume: bool
) -> _Plan[C, R]:
    check_folder(folder)
    files = _record_files(folder)
    if files and not resume:
        raise ExperimentError(
            f"{folder / RUNS} already holds {len(files)} run record(s) of an earlier sweep: add"
            " --resume to keep them and run only the runs they lack, or choose another"
            " -o/--output"
        )
    where = {rid: i for i, rid in enumerate(ids)}
    resumed: list[Outcome[C, R]] = []
    recomputed: list[str] = []
    done: set[int] = set()
    for p in files:
        i = where.get(p.stem)
        if i is None:
            raise ExperimentError(
                f"{p} is {_foreign(p, codec, configs)}: --resume continues the sweep that made"
                " the folder, with the same settings; choose another -o/--output for a new one"
            )
        try:
            o = read_record(p, codec)
        except FormatError as e:
            recomputed.append(f"{codec.label(configs[i])}: its record is unreadable ({e.message})")
            continue
        if o.failed:
            recomputed.append(f"{codec.label(configs[i])}: it failed before ({o.error_type})")
            continue
        o.index, o.config = i, configs[i]
        resumed.append(o)
        done.add(i)
    todo = [i for i in range(len(configs)) if i not in done]
    return _Plan(todo, resumed, recomputed)


# ---------------------------------------------------------------- in a worker
_DONE, _RAISED = "ok", "raised"


def _crash_once(where: str | None) -> None:
    """The test hook (module docstring): the first worker that finds no marker in
    ``where`` (the driver's ``MBDS_TEST_CRASH_ONCE``, handed to every task) dies."""
    if not where:
        return
    try:
        fd = os.open(os.path.join(where, "crashed"), os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except OSError:
        return
    os.close(fd)
    os._exit(1)


def _guarded(run: Callable[[Any], Any], config: Any, crash: str | None) -> tuple[Any, ...]:
    """Run one configuration; an exception comes back as a value, not raised. ``crash``:
    the test hook's folder (``None`` in the driver, and whenever the hook is off)."""
    _crash_once(crash)
    t0 = time.perf_counter()
    try:
        result = run(config)
    except Exception as e:  # the run failed: recorded, and the sweep goes on
        tb = traceback.format_exc(limit=-12)
        return (_RAISED, type(e).__name__, str(e), tb, time.perf_counter() - t0)
    return (_DONE, result, time.perf_counter() - t0)


# ---------------------------------------------------------------- progress
class SweepProgress(Protocol):
    def started(self, index: int) -> None: ...

    def finished(self, index: int, outcome: Outcome[Any, Any]) -> None: ...


def _clock(s: float) -> str:
    """``1h05m``, ``12m30s`` or ``45s``."""
    m, sec = divmod(int(round(s)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{sec:02d}s" if m else f"{sec}s"


class RunBar(Generic[C]):
    """A one-line progress bar on stderr over finished runs: ``done/total``, the failures,
    the runs resumed from records, elapsed time and an ETA.

    Runs cost very different times, so the ETA sums, over the runs still to do, the mean
    cost of the finished runs of the same group (``groups(config)[0]``; the next key of
    ``groups`` when that group has none yet), divided by the runs at once (``jobs``).
    Until every group still to run has a cost, no ETA is shown.
    """

    def __init__(
        self,
        configs: Sequence[C],
        enabled: bool,
        jobs: int = 1,
        *,
        groups: Callable[[C], tuple[Any, ...]] = lambda c: (c,),
        label: Callable[[C], str] = str,
        resumed: int = 0,
    ) -> None:
        self.configs = list(configs)
        self.total, self.done, self.failed, self.enabled = len(self.configs), 0, 0, enabled
        self.jobs = max(1, jobs)
        self.groups, self.label, self.resumed = groups, label, resumed
        self.t0 = time.perf_counter()
        self.left: dict[Any, int] = {}
        for c in self.configs:
            g = groups(c)[0]
            self.left[g] = self.left.get(g, 0) + 1
        self.cost: dict[Any, list[float]] = {}

    def eta(self) -> float | None:
        """Seconds still to go, or ``None`` while some group has no finished run."""
        total, runs = 0.0, 0
        keys = {self.groups(c)[0]: self.groups(c) for c in self.configs}
        for g, n in self.left.items():
            if not n:
                continue
            seen = next((self.cost[k] for k in keys[g] if self.cost.get(k)), None)
            if not seen:
                return None
            total += n * sum(seen) / len(seen)
            runs += n
        return total / min(self.jobs, runs) if runs else 0.0

    def update(self, cfg: C, seconds: float, failed: bool = False) -> None:
        self.done += 1
        self.failed += failed
        keys = self.groups(cfg)
        self.left[keys[0]] -= 1
        if not failed and math.isfinite(seconds):
            for k in keys:
                self.cost.setdefault(k, []).append(seconds)
        self.draw(self.label(cfg))

    def started(self, index: int) -> None:
        pass

    def finished(self, index: int, outcome: Outcome[Any, Any]) -> None:
        self.update(self.configs[index], outcome.seconds, outcome.failed)

    def draw(self, label: str = "") -> None:
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        eta = self.eta()
        shown = "ETA after one run of each kind" if eta is None else f"ETA {_clock(eta)}"
        width = 24
        fill = int(width * self.done / self.total) if self.total else width
        bar = "#" * fill + "-" * (width - fill)
        extra = f"  {self.failed} failed" if self.failed else ""
        if self.resumed:
            extra += f"  ({self.resumed} resumed)"
        sys.stderr.write(
            f"\r[{bar}] {self.done}/{self.total} runs{extra}  {_clock(el)} elapsed"
            f"  {shown:<30}  {label[:40]:<40}"
        )
        if self.done == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


# ---------------------------------------------------------------- executors
@dataclass(frozen=True)
class Executor:
    """Where a sweep's runs run (module docstring).

    Attributes:
        kind: ``local`` or ``ray``.
        jobs: ``local``: worker processes (1: in this process).
        address: ``ray``: ``auto`` or ``HOST:PORT`` of a running cluster; ``None``: a
            local Ray with this machine's cores (or the Ray this process already has).
        cpus_per_run: ``ray``: the CPUs a run's task asks for (``num_cpus``).
        max_retries: how often a run whose worker died is started again.
        mp_context: ``local``: the multiprocessing start method of the worker processes
            (``None``: the platform's default; ``spawn`` for runs that use torch).
    """

    kind: str = "local"
    jobs: int = 1
    address: str | None = None
    cpus_per_run: float = 1.0
    max_retries: int = MAX_RETRIES
    mp_context: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise ExperimentError(
                f"unknown executor {self.kind!r}: choose from {', '.join(EXECUTORS)}"
            )
        if self.kind == "local" and self.address is not None:
            raise ExperimentError(
                "--address names a Ray cluster: use it with --executor ray",
            )
        if not (self.cpus_per_run > 0 and math.isfinite(self.cpus_per_run)):
            raise ExperimentError(f"--cpus-per-run {self.cpus_per_run}: must be a number > 0")

    def slots(self) -> int:
        """Runs at once (for an ETA): ``jobs``, or the CPUs of the Ray this process is
        connected to (this machine's cores before it is) over ``cpus_per_run``."""
        if self.kind == "local":
            return max(1, self.jobs)
        cpus = 0.0
        ray = sys.modules.get("ray")
        if ray is not None and ray.is_initialized():
            cpus = float(ray.cluster_resources().get("CPU", 0.0))
        return max(1, int((cpus or _cores()) // self.cpus_per_run))

    def describe(self) -> str:
        """``local, 2 worker processes``, ``ray (a local Ray), 1 CPU per run``, ..."""
        if self.kind == "local":
            return (
                "local, in one process"
                if self.jobs <= 1
                else f"local, {self.jobs} worker processes"
            )
        where = "a local Ray" if self.address is None else f"the Ray cluster at {self.address}"
        return f"ray ({where}), {self.cpus_per_run:g} CPU per run"


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ExperimentError(f"--executor ray needs Ray: {RAY_INSTALL}") from None
    return ray


def _ray_temp_dir() -> Path:
    return Path(os.environ.get("RAY_TMPDIR") or "/tmp") / "ray"


def resolve_address(address: str) -> str:
    """``HOST:PORT`` for ``address`` (``auto``: ``RAY_ADDRESS``, or the cluster ``ray start``
    last started on this machine), probed with a TCP connect of :data:`PROBE_SECONDS`.

    Raises:
        ExperimentError: no cluster to find for ``auto``, a malformed address, or nothing
            listening there (one line, saying how to start a cluster).
    """
    given = address
    if address == "auto":
        env = os.environ.get("RAY_ADDRESS", "").strip()
        if env and env != "auto":
            address = env
        else:
            current = _ray_temp_dir() / "ray_current_cluster"
            try:
                address = current.read_text(encoding="utf-8").strip()
            except OSError:
                address = ""
            if not address:
                raise ExperimentError(
                    "--address auto: no Ray cluster found (RAY_ADDRESS is not set and no"
                    f" `ray start --head` on this machine wrote {current}): start one with"
                    " `ray start --head`, pass --address HOST:PORT, or leave --address out"
                    " to run on a local Ray"
                )
    if address.startswith("ray://"):
        raise ExperimentError(
            f"--address {given}: Ray Client addresses (ray://) are not supported: run the"
            " command on a machine of the cluster with --address auto or HOST:PORT"
        )
    host, sep, port_text = address.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        port = -1
    if not sep or not host or not 0 < port < 65536:
        raise ExperimentError(f"--address {given}: expected auto or HOST:PORT, e.g. 10.0.0.5:6379")
    try:
        with socket.create_connection((host.strip("[]"), port), timeout=PROBE_SECONDS):
            pass
    except OSError as e:
        why = "timed out" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        shown = address if address == given else f"{address} (from --address {given})"
        raise ExperimentError(
            f"cannot reach a Ray cluster at {shown}: {why}; start one there with"
            " `ray start --head` (and `ray start --address HOST:PORT` on the other machines),"
            " or check the address"
        ) from None
    return address


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class _Ray:
    """A connection to Ray for the length of a sweep: the Ray this process already has, a
    cluster at an address, or a local Ray that is shut down after."""

    def __init__(self, ex: Executor) -> None:
        self.ex = ex
        self.ray = _import_ray()
        self.owned = False

    def __enter__(self) -> Any:
        ray = self.ray
        # an address is probed even when this process has a Ray already: a wrong one is
        # said at once
        address = resolve_address(self.ex.address) if self.ex.address is not None else None
        if ray.is_initialized():
            return ray
        quiet = dict(log_to_driver=False, logging_level=logging.ERROR)
        if address is not None:
            try:
                ray.init(address=address, **quiet)
            except (ConnectionError, RuntimeError, ValueError) as e:
                first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
                raise ExperimentError(f"cannot connect to Ray at {address}: {first}") from None
        else:
            ray.init(num_cpus=_cores(), include_dashboard=False, **quiet)
        self.owned = True
        return ray

    def __exit__(self, *exc: object) -> None:
        if self.owned:
            self.ray.shutdown()


# ---------------------------------------------------------------- the sweep
@dataclass
class SweepReport(Generic[C, R]):
    """What a sweep did: every configuration's :class:`Outcome`, in input order."""

    outcomes: list[Outcome[C, R]]
    recomputed: list[str] = field(default_factory=list)
    """Runs that had a record and ran again, with why (unreadable, or failed before)."""
    executor: str = ""
    label: Callable[[C], str] = str

    @property
    def results(self) -> list[R]:
        """The finished runs' results, in input order."""
        return [o.result for o in self.outcomes if o.result is not None]

    @property
    def failures(self) -> list[Outcome[C, R]]:
        return [o for o in self.outcomes if o.failed]

    @property
    def resumed(self) -> int:
        return sum(o.resumed for o in self.outcomes)

    def failed_json(self, codec: RecordCodec[C, R]) -> list[dict[str, Any]]:
        """The failed runs for a results file: configuration and error."""
        out = []
        for o in self.failures:
            err = o.error_json()
            err.pop("traceback")
            out.append({"run_id": o.run_id, "config": codec.config_to_json(o.config), "error": err})
        return out

    def summary(self) -> str:
        """Lines for stderr: runs done, resumed and recomputed, and every failure."""
        n = len(self.outcomes)
        lines = [
            f"{n} runs on {self.executor}: {n - self.resumed} ran now, {self.resumed} resumed"
            " from their records"
        ]
        lines += [f"  ran again: {why}" for why in self.recomputed]
        bad = self.failures
        if bad:
            lines.append(f"{len(bad)} of {n} runs failed (their records are in runs/):")
            lines += [f"  {self.label(o.config)}: {o.error_type}: {o.error}" for o in bad]
        else:
            lines.append(f"0 of {n} runs failed")
        return "\n".join(lines)


def run_sweep(
    configs: Iterable[C],
    run: Callable[[C], R],
    codec: RecordCodec[C, R],
    folder: Path | None,
    *,
    executor: Executor | None = None,
    resume: bool = False,
    progress: Callable[[list[C], int], SweepProgress] | None = None,
    on_outcome: Callable[[Outcome[C, R]], None] | None = None,
    priority: Callable[[C], Any] | None = None,
    worker_init: tuple[Callable[..., None], tuple[Any, ...]] | None = None,
    poll: Callable[[], None] | None = None,
) -> SweepReport[C, R]:
    """Run every configuration with ``run`` on ``executor``, writing each run's record to
    ``folder/runs/`` as it finishes (``folder`` ``None``: no records, no resume).

    Args:
        configs: the runs (distinct run ids).
        run: a module-level function, ``run(config) -> result``.
        codec: the records' :class:`RecordCodec`.
        folder: the results folder (module docstring: what it may already hold).
        executor: where to run (default: ``local``, in this process).
        resume: skip the runs whose records are complete and valid.
        progress: ``progress(configs to run, runs resumed)`` -> an object told when each
            run starts and finishes (indices into the list it was given).
        on_outcome: called with every outcome of this sweep as it comes (resumed ones
            first).
        priority: a sort key: the runs are started in this order (the report keeps
            the input order).
        worker_init: ``(initializer, args)`` of the local worker processes.
        poll: called about every 0.2 s while the driver waits (local worker processes).

    Raises:
        ExperimentError: the folder is a file, holds another sweep's records, or holds
            records without ``resume``; Ray is missing or unreachable; a run listed twice.
            All before anything is written.
    """
    ex = executor or Executor()
    cfgs = list(configs)
    ids = [run_id(codec, c) for c in cfgs]
    if len(set(ids)) != len(ids):
        twice = next(c for i, c in enumerate(cfgs) if ids[i] in ids[:i])
        raise ExperimentError(f"the sweep lists {codec.label(twice)} twice")
    plan: _Plan[C, R] = (
        _plan(folder, codec, cfgs, ids, resume) if folder is not None else _Plan([], [], [])
    )
    if folder is None:
        plan.todo = list(range(len(cfgs)))
    outcomes: list[Outcome[C, R] | None] = [None] * len(cfgs)
    for o in plan.resumed:
        outcomes[o.index] = o
    todo = list(plan.todo)
    if priority is not None:
        key = priority
        todo.sort(key=lambda i: key(cfgs[i]))
    described = ex.describe()

    def finish(i: int, status: tuple[Any, ...]) -> None:
        if status[0] == _DONE:
            o: Outcome[C, R] = Outcome(i, cfgs[i], ids[i], status[1], seconds=float(status[2]))
        else:
            _, kind, msg, tb, secs = status
            o = Outcome(i, cfgs[i], ids[i], None, kind, msg, tb, float(secs))
        outcomes[i] = o
        if folder is not None:
            _write_record(folder, codec, o, described)
        if bar is not None:
            bar.finished(slot[i], o)
        if on_outcome:
            on_outcome(o)

    def start(i: int) -> None:
        if bar is not None:
            bar.started(slot[i])

    backend: Any = _Ray(ex) if ex.kind == "ray" else None
    if backend is not None:
        ray = backend.__enter__()  # connects (or fails) before anything is written
    bar = progress([cfgs[i] for i in plan.todo], len(plan.resumed)) if progress else None
    slot = {i: n for n, i in enumerate(plan.todo)}  # sweep index -> the bar's index
    try:
        if folder is not None:
            (Path(folder) / RUNS).mkdir(parents=True, exist_ok=True)
        if on_outcome:
            for o in plan.resumed:
                on_outcome(o)
        if not todo:
            pass  # every run was resumed
        elif backend is not None:
            _on_ray(ray, ex, run, cfgs, todo, start, finish)
        elif ex.jobs <= 1 or len(todo) <= 1:
            for i in todo:
                start(i)
                finish(i, _guarded(run, cfgs[i], None))
        else:
            _on_pool(ex, run, cfgs, todo, start, finish, worker_init, poll)
    finally:
        if backend is not None:
            backend.__exit__(None, None, None)
    done = [o for o in outcomes if o is not None]
    assert len(done) == len(cfgs), "a run of the sweep has no outcome"
    return SweepReport(done, plan.recomputed, described, codec.label)


def _on_ray(
    ray: Any,
    ex: Executor,
    run: Callable[[Any], Any],
    cfgs: Sequence[Any],
    todo: Sequence[int],
    start: Callable[[int], None],
    finish: Callable[[int, tuple[Any, ...]], None],
) -> None:
    task = ray.remote(num_cpus=ex.cpus_per_run, max_retries=ex.max_retries, retry_exceptions=False)(
        _guarded
    )
    refs = {}
    for i in todo:
        refs[task.remote(run, cfgs[i], os.environ.get(CRASH_HOOK) or None)] = i
        start(i)
    pending = list(refs)
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=0.5)
            for ref in ready:
                i = refs[ref]
                try:
                    status = ray.get(ref)
                except ray.exceptions.RayError as e:  # the worker died more than max_retries
                    first = str(e).strip().splitlines()
                    msg = first[0] if first else type(e).__name__
                    status = (_RAISED, type(e).__name__, msg, "", 0.0)
                finish(i, status)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise


def _on_pool(
    ex: Executor,
    run: Callable[[Any], Any],
    cfgs: Sequence[Any],
    todo: Sequence[int],
    start: Callable[[int], None],
    finish: Callable[[int, tuple[Any, ...]], None],
    worker_init: tuple[Callable[..., None], tuple[Any, ...]] | None,
    poll: Callable[[], None] | None,
) -> None:
    import multiprocessing

    ctx = multiprocessing.get_context(ex.mp_context) if ex.mp_context else None
    init, initargs = worker_init if worker_init else (None, ())
    left = list(todo)
    crash = os.environ.get(CRASH_HOOK) or None
    started: set[int] = set()
    breaks = 0
    while left:
        with ProcessPoolExecutor(
            max_workers=ex.jobs, mp_context=ctx, initializer=init, initargs=initargs
        ) as pool:
            futs: dict[Future[tuple[Any, ...]], int] = {}
            for i in left:
                futs[pool.submit(_guarded, run, cfgs[i], crash)] = i
                if i not in started:
                    started.add(i)
                    start(i)
            pending = set(futs)
            broken = False
            while pending:
                done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                if poll:
                    poll()
                for f in done:
                    i = futs[f]
                    try:
                        status = f.result()
                    except BrokenProcessPool:
                        broken = True
                        continue
                    left.remove(i)
                    finish(i, status)
        if poll:
            poll()
        if broken:
            breaks += 1
            if breaks > ex.max_retries:
                for i in list(left):
                    left.remove(i)
                    why = (
                        f"a worker process died {breaks} times while this run was to do"
                        " (killed, or out of memory?)"
                    )
                    finish(i, (_RAISED, "WorkerDied", why, "", 0.0))
