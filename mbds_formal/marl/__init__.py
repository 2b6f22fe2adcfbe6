"""marl stage: shielded multi-agent reinforcement learning on PettingZoo environments.

What a user starts from: the shield wrapper and the runtime monitor, the learners
(CQ-learning and independent Q-learning, one file each), and the experiment runner
with its results (records, summaries with Welch's tests, files). Names are imported
on first use, so importing one module of the stage does not import the others.
"""

from __future__ import annotations

from mbds_formal._lazy import lazy_exports

_M = "mbds_formal.marl."
_EXPORTS: dict[str, tuple[str, str | None]] = {
    # the wrapper and the monitor
    "ShieldedParallelEnv": (_M + "wrapper", "ShieldedParallelEnv"),
    "MonitoredParallelEnv": (_M + "wrapper", "MonitoredParallelEnv"),
    "ShieldableEnv": (_M + "wrapper", "ShieldableEnv"),
    "RuntimeMonitor": (_M + "monitor", "RuntimeMonitor"),
    "Violation": (_M + "monitor", "Violation"),
    # learners
    "Learner": (_M + "learners", "Learner"),
    "SoloLearner": (_M + "learners", "SoloLearner"),
    "Transition": (_M + "learners", "Transition"),
    "IndependentQ": (_M + "learners", "IndependentQ"),
    "QConfig": (_M + "learners", "QConfig"),
    "train_solo": (_M + "learners", "train_solo"),
    "CQLearner": (_M + "cq", "CQLearner"),
    "CQConfig": (_M + "cq", "CQConfig"),
    # the runner and its results
    "METHODS": (_M + "experiment", "METHODS"),
    "run_one": (_M + "experiment", "run_one"),
    "run_experiment": (_M + "experiment", "run_experiment"),
    "RunConfig": (_M + "results", "RunConfig"),
    "RunResult": (_M + "results", "RunResult"),
    "read_results": (_M + "results", "read_results"),
    "write_results": (_M + "results", "write_results"),
    "summarize": (_M + "results", "summarize"),
    "compare": (_M + "results", "compare"),
}
"""Public name -> (module, attribute)."""

__all__ = list(_EXPORTS)

__getattr__, __dir__ = lazy_exports("mbds_formal.marl", _EXPORTS, globals())
