"""The evaluation protocol, result tables in the paper's layout, and the policy registry."""

from forkctl.bench.evaluate import EvaluationResult, RunRecord, evaluate
from forkctl.bench.paper import PAPER_CNN_LSTM, paper_success_rate
from forkctl.bench.registry import POLICIES, UnknownPolicyError, resolve_factory
from forkctl.rollout import run_episode

__all__ = [
    "PAPER_CNN_LSTM",
    "POLICIES",
    "EvaluationResult",
    "RunRecord",
    "UnknownPolicyError",
    "evaluate",
    "paper_success_rate",
    "resolve_factory",
    "run_episode",
]
