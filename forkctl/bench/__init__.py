"""The evaluation protocol, result tables in the paper's layout, and the policy registry."""

from forkctl.lazy import lazy_exports

_EXPORTS = {
    "PAPER_CNN_LSTM": "forkctl.bench.paper",
    "POLICIES": "forkctl.bench.registry",
    "EvaluationResult": "forkctl.bench.evaluate",
    "RunRecord": "forkctl.bench.evaluate",
    "UnknownPolicyError": "forkctl.bench.registry",
    "evaluate": "forkctl.bench.evaluate",
    "paper_success_rate": "forkctl.bench.paper",
    "resolve_factory": "forkctl.bench.registry",
    "run_episode": "forkctl.rollout",
}

__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)  # PEP 562: imported on use
