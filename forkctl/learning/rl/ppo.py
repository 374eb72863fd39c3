"""PPO on the vector environment, in one readable module (CleanRL's ``ppo_continuous_action``).

The agent drives ``PalletPickupVectorEnv`` (the batch simulator) from the pallet's pose
(``forkctl.learning.rl.policy.features``), with the environment's shaped reward. Per
update: ``rollout_steps`` steps of every lane, generalized advantage estimation
(bootstrapping a timed-out lane from its last observation), then ``epochs`` passes of
clipped-surrogate minibatch updates of a Gaussian actor and a separate critic. Every
``validate_every`` updates the actor's mean drives ``validation`` closed loop on the
batch simulator, and the checkpoint with the best clean success (then success, then
shorter runs) is kept as ``best.npz``; ``curve.csv`` and ``curve.png`` hold success
against environment steps.

During training the observed pose can be perturbed (``pose_bias``, drawn per episode,
and ``pose_noise``, per step: sigmas of along, lateral, heading), so that the policy
stays on course when the pose comes from a camera estimate instead of the ground truth.

It trains on the CPU whether or not CUDA is present: the networks are two layers of 128
and the simulator is numpy, so a GPU would wait on copies.
"""

from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from forkctl.envs import PalletPickupVectorEnv
from forkctl.learning.rl.policy import FEATURES, FORMAT, PPONetwork, features
from forkctl.sim.batch import OUTCOMES, BatchKinematicSim, compile_step
from forkctl.types import Outcome
from forkctl.world.situations import DOMAIN, Situation
from forkctl.world.success import relative_poses

VALIDATION = DOMAIN.stratified(64, seed=7)
"""The placements the checkpoints are chosen on (never the bench's held-out sample)."""
VALIDATION_SEED = 10_000
"""Attempt seed of the first validation placement (the others count up)."""


@dataclass(frozen=True)
class PPOConfig:
    """PPO's settings (CleanRL's names where it has one)."""

    total_steps: int = 14_000_000
    num_envs: int = 128
    rollout_steps: int = 128
    epochs: int = 6
    minibatches: int = 8
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.995
    gae_lambda: float = 0.95
    clip: float = 0.2
    entropy: float = 0.0
    value_weight: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = 0.03
    hidden: int = 128
    initial_log_std: float = -2.3
    situations: str = "domain"
    near_starts: float = 0.5
    """The share of training episodes that start on the pallet's axis before it (the
    environment's ``near_starts``), so that the last metres are met from the start."""
    pose_noise: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Per-step sigmas of along (m), lateral (m), heading (rad) added to the observed pose."""
    pose_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Per-episode sigmas of a constant offset of the observed pose (an estimator's bias)."""
    warm_start: int = 0
    """Placements the teacher drives before PPO starts (``train``'s ``teacher``), whose
    commands the actor is fitted to first; 0: PPO from scratch."""
    warm_start_epochs: int = 30
    value_warmup: int = 10
    """Updates of the critic alone after a warm start, before the actor moves."""
    seed: int = 0
    validate_every: int = 10
    minutes: float | None = None
    """Stop after this many minutes of training (the best checkpoint so far is kept)."""
    threads: int = 1
    backend: str = "auto"
    """The batch simulator's (``BatchKinematicSim``'s): ``"auto"`` (numba where it is
    installed), ``"numpy"`` or ``"numba"``. The lanes are the single simulator's either
    way, but round-off differs, and with it the run: the shipped weights were trained on
    ``"numpy"``."""


class Agent(nn.Module):
    """Gaussian actor (state-independent log-std) and critic, two tanh MLPs."""

    def __init__(self, hidden: int, initial_log_std: float) -> None:
        super().__init__()

        def mlp(out: int, gain: float) -> nn.Sequential:
            layers = [nn.Linear(FEATURES, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh()]
            layers.append(nn.Linear(hidden, out))
            for layer in layers:
                if isinstance(layer, nn.Linear):
                    nn.init.orthogonal_(layer.weight, math.sqrt(2))
                    nn.init.zeros_(layer.bias)
            nn.init.orthogonal_(layers[-1].weight, gain)
            return nn.Sequential(*layers)

        self.actor, self.critic = mlp(2, 0.01), mlp(1, 1.0)
        self.log_std = nn.Parameter(torch.full((2,), float(initial_log_std)))

    def value(self, x: torch.Tensor) -> torch.Tensor:
        return self.critic(x).squeeze(-1)

    def distribution(self, x: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(self.actor(x), self.log_std.exp().expand(x.shape[0], 2))

    def network(self, header: dict) -> PPONetwork:
        """The actor as the numpy network a ``PPOPolicy`` drives."""
        linears = [m for m in self.actor if isinstance(m, nn.Linear)]
        layers = [
            (m.weight.detach().cpu().numpy().T.copy(), m.bias.detach().cpu().numpy().copy())
            for m in linears
        ]
        return PPONetwork(layers, {"format": FORMAT, **header})


@dataclass
class Validation:
    """The validation placements' shares of success and clean success, the mean run
    length in steps, and the count of each outcome."""

    success: float
    clean: float
    mean_steps: float
    outcomes: dict = field(default_factory=dict)

    def key(self) -> tuple:
        return (self.clean, self.success, -self.mean_steps)


def validate(
    policy_network: PPONetwork,
    situations: tuple[Situation, ...] = VALIDATION,
    first_seed: int = VALIDATION_SEED,
    backend: str = "auto",
) -> Validation:
    """The actor's mean driving every placement once, closed loop, all lanes at once (on a
    batch with ``backend``)."""
    batch = BatchKinematicSim(len(situations), backend=backend)
    observation = batch.reset(situations, [first_seed + i for i in range(len(situations))])
    last = np.zeros((len(situations), 2), dtype=np.float32)
    while batch.running.any():
        relative = relative_poses(observation.trucks, observation.pallets)
        action = policy_network(features(relative, observation.twists, last))
        last = action.astype(np.float32)
        observation = batch.step(action).observation
    outcomes = batch.outcomes
    success = outcomes == OUTCOMES.index(Outcome.SUCCESS)
    clean = success & (batch.max_contact_area_seen == 0.0)
    counts = {o.value: int((outcomes == i).sum()) for i, o in enumerate(OUTCOMES) if i}
    return Validation(float(success.mean()), float(clean.mean()), float(batch.steps.mean()), counts)


class _Rollouts:
    """The lanes' experience of one update, and the state carried between updates."""

    def __init__(self, config: PPOConfig, rng: np.random.Generator) -> None:
        n, horizon = config.num_envs, config.rollout_steps
        self.config, self.rng = config, rng
        self.envs = PalletPickupVectorEnv(
            n,
            situations=config.situations,
            privileged=True,
            images=False,
            autoreset_mode="SameStep",
            near_starts=config.near_starts,
            backend=config.backend,
        )
        self.noise, self.bias_sigma = np.array(config.pose_noise), np.array(config.pose_bias)
        self.bias = rng.standard_normal((n, 3)) * self.bias_sigma
        self.last = np.zeros((n, 2), dtype=np.float32)
        observations, _ = self.envs.reset(seed=config.seed)
        self.x = self.observe(observations["pose"], observations["twist"], self.last)
        self.buffers = {
            "x": np.zeros((horizon, n, FEATURES), np.float32),
            "action": np.zeros((horizon, n, 2), np.float32),
            "logp": np.zeros((horizon, n), np.float32),
            "value": np.zeros((horizon, n), np.float32),
            "reward": np.zeros((horizon, n), np.float32),
            "done": np.zeros((horizon, n), np.float32),
        }
        self.episodes: list[bool] = []

    def observe(self, pose: np.ndarray, twist: np.ndarray, last: np.ndarray, lanes=slice(None)):
        relative = relative_poses(pose[:, :3].astype(np.float64), pose[:, 3:].astype(np.float64))
        if self.noise.any() or self.bias_sigma.any():
            relative = relative + self.bias[lanes]
            relative += self.rng.standard_normal(relative.shape) * self.noise
        return features(relative, twist, last)

    @torch.no_grad()
    def collect(self, agent: Agent) -> None:
        """``rollout_steps`` steps of every lane into the buffers."""
        buffers, gamma = self.buffers, self.config.gamma
        for t in range(self.config.rollout_steps):
            tx = torch.from_numpy(self.x)
            dist = agent.distribution(tx)
            action = dist.sample()
            buffers["logp"][t] = dist.log_prob(action).sum(-1).numpy()
            buffers["value"][t] = agent.value(tx).numpy()
            buffers["x"][t], buffers["action"][t] = self.x, action.numpy()
            clipped = np.clip(action.numpy(), -1.0, 1.0)
            observations, reward, terminated, truncated, info = self.envs.step(clipped)
            done = terminated | truncated
            self.last = clipped.astype(np.float32)
            if done.any():
                lanes = np.flatnonzero(done)
                if truncated.any():  # a timed-out lane is bootstrapped from where it was
                    final, cut = info["final_obs"], np.flatnonzero(truncated)
                    fx = self.observe(final["pose"][cut], final["twist"][cut], self.last[cut], cut)
                    reward = reward.copy()
                    reward[cut] += gamma * agent.value(torch.from_numpy(fx)).numpy()
                self.episodes.extend(bool(s) for s in info["is_success"][lanes])
                self.last[lanes] = 0.0
                self.bias[lanes] = self.rng.standard_normal((len(lanes), 3)) * self.bias_sigma
            buffers["reward"][t], buffers["done"][t] = reward, done
            self.x = self.observe(observations["pose"], observations["twist"], self.last)

    @torch.no_grad()
    def advantages(self, agent: Agent) -> tuple[np.ndarray, np.ndarray]:
        """Generalized advantage estimates and the returns they imply."""
        buffers, config = self.buffers, self.config
        next_value = agent.value(torch.from_numpy(self.x)).numpy()
        advantages = np.zeros_like(buffers["reward"])
        running = np.zeros(config.num_envs, np.float32)
        for t in reversed(range(config.rollout_steps)):
            following = next_value if t == config.rollout_steps - 1 else buffers["value"][t + 1]
            alive = 1.0 - buffers["done"][t]
            delta = buffers["reward"][t] + config.gamma * following * alive - buffers["value"][t]
            running = delta + config.gamma * config.gae_lambda * alive * running
            advantages[t] = running
        return advantages, advantages + buffers["value"]


def demonstrations(
    teacher, situations, seeds, backend: str = "auto"
) -> tuple[np.ndarray, np.ndarray]:
    """The actor's inputs and the ``teacher``'s commands (a factory of ``Policy``, one per
    lane) where it drives ``situations`` with ``seeds``, all lanes on one batch."""
    lanes = len(situations)
    batch = BatchKinematicSim(lanes, backend=backend)
    observation = batch.reset(situations, seeds)
    teachers = [teacher() for _ in range(lanes)]
    for policy in teachers:
        policy.reset()
    last = np.zeros((lanes, 2), dtype=np.float32)
    inputs, targets = [], []
    while batch.running.any():
        run = np.flatnonzero(batch.running)
        commands = np.zeros((lanes, 2))
        for lane in run.tolist():
            command = teachers[lane].act(observation.lane(lane))
            commands[lane] = command.speed, command.steer
        commands = np.clip(commands, -1.0, 1.0)
        relative = relative_poses(observation.trucks[run], observation.pallets[run])
        inputs.append(features(relative, observation.twists[run], last[run]))
        targets.append(commands[run].astype(np.float32))
        last[run] = commands[run]
        observation = batch.step(commands).observation
    return np.concatenate(inputs), np.concatenate(targets)


def _clone(agent: Agent, inputs: np.ndarray, targets: np.ndarray, epochs: int, log) -> None:
    """Fit the actor's mean to the teacher's commands (mean squared error)."""
    optimizer = torch.optim.Adam(agent.actor.parameters(), lr=1e-3)
    x, y = torch.from_numpy(inputs), torch.from_numpy(targets)
    for _ in range(epochs):
        order = torch.randperm(len(x))
        for start in range(0, len(x), 512):
            index = order[start : start + 512]
            loss = (agent.actor(x[index]) - y[index]).pow(2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    log(f"warm start: the actor fitted to {len(x):,} teacher commands (last loss {loss:.2e})")


def train(
    config: PPOConfig, out: str | Path, progress: bool = True, log=print, teacher=None
) -> dict:
    """Train PPO; writes ``best.npz``, ``last.npz``, ``curve.csv``, ``curve.png`` and
    ``summary.json`` into ``out``; the summary. Ctrl-C stops it with all of them kept.
    With ``config.warm_start``, ``teacher`` (a factory of ``Policy``: the MPC expert,
    handed in by the caller) drives that many placements first and the actor starts as
    its clone."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    rollouts = _Rollouts(config, np.random.default_rng(config.seed))
    if rollouts.envs.batch.backend == "numba":  # before the bar, with its own line
        compile_step(progress)
    agent = Agent(config.hidden, config.initial_log_std)
    if config.warm_start:
        if teacher is None:
            raise ValueError("a warm start needs a teacher")
        situations = DOMAIN.sample(config.warm_start, seed=config.seed + 1_000)
        seeds = [20_000 + i for i in range(len(situations))]
        demonstrated = demonstrations(teacher, situations, seeds, config.backend)
        _clone(agent, *demonstrated, config.warm_start_epochs, log)
    optimizer = torch.optim.Adam(agent.parameters(), lr=config.learning_rate, eps=1e-5)
    per_update = config.num_envs * config.rollout_steps
    updates = max(1, config.total_steps // per_update)
    header = {"config": asdict(config)}
    best, rows, steps, started = None, [], 0, time.perf_counter()
    interrupted = False
    bar = tqdm(total=updates * per_update, unit="step", unit_scale=True, disable=not progress)
    try:
        for update in range(1, updates + 1):
            if config.anneal_lr:
                fraction = 1.0 - (update - 1) / updates
                optimizer.param_groups[0]["lr"] = config.learning_rate * fraction
            rollouts.collect(agent)
            steps += per_update
            advantages, returns = rollouts.advantages(agent)
            warming = bool(config.warm_start) and update <= config.value_warmup
            stats = _update(
                agent, optimizer, config, rollouts.buffers, advantages, returns, not warming
            )
            recent = rollouts.episodes[-500:]
            bar.update(per_update)
            bar.set_postfix(
                train_success=f"{np.mean(recent):.2f}" if recent else "-",
                std=f"{agent.log_std.exp().mean().item():.2f}",
            )
            elapsed = (time.perf_counter() - started) / 60
            timed_out = config.minutes is not None and elapsed >= config.minutes
            if update % config.validate_every == 0 or update == updates or timed_out:
                network = agent.network({**header, "steps": steps})
                result = validate(network, backend=config.backend)
                rows.append(
                    {
                        "steps": steps,
                        "minutes": round(elapsed, 2),
                        "success": result.success,
                        "clean": result.clean,
                        "train_success": float(np.mean(recent)) if recent else float("nan"),
                        "mean_steps": result.mean_steps,
                        **stats,
                    }
                )
                _write_curve(out, rows)
                network.save(out / "last.npz")
                if best is None or result.key() > best[0].key():
                    best = (result, steps)
                    network.header["validation"] = asdict(result)
                    network.save(out / "best.npz")
                log(
                    f"{steps:>10,} steps  {elapsed:5.1f} min  validation success "
                    f"{result.success:.1%} clean {result.clean:.1%}  {result.outcomes}"
                )
            if timed_out:
                log(f"stopped after {elapsed:.1f} minutes (--minutes {config.minutes:g})")
                break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    summary = {
        "steps": steps,
        "minutes": round((time.perf_counter() - started) / 60, 2),
        "best": None if best is None else {**asdict(best[0]), "steps": best[1]},
        "config": asdict(config),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if interrupted:  # what was finished is written; the caller sees the interrupt
        agent.network({**header, "steps": steps}).save(out / "last.npz")
        kept = [p.name for p in sorted(out.iterdir()) if p.suffix in (".npz", ".csv", ".json")]
        log(f"interrupted after {steps:,} steps; kept {', '.join(kept)}")
        raise KeyboardInterrupt
    return summary


def _update(
    agent, optimizer, config: PPOConfig, buffers, advantages, returns, actor: bool = True
) -> dict:
    """``epochs`` passes of minibatch clipped-surrogate updates (of the critic alone
    unless ``actor``); the last pass's losses."""
    x = torch.from_numpy(buffers["x"].reshape(-1, FEATURES))
    actions = torch.from_numpy(buffers["action"].reshape(-1, 2))
    old_logp = torch.from_numpy(buffers["logp"].reshape(-1))
    adv = torch.from_numpy(advantages.reshape(-1))
    ret = torch.from_numpy(returns.reshape(-1))
    size = x.shape[0]
    batch = size // config.minibatches
    stats = {}
    for _ in range(config.epochs):
        order = torch.randperm(size)
        kls = []
        for start in range(0, size, batch):
            index = order[start : start + batch]
            dist = agent.distribution(x[index])
            logp = dist.log_prob(actions[index]).sum(-1)
            ratio = (logp - old_logp[index]).exp()
            a = adv[index]
            a = (a - a.mean()) / (a.std() + 1e-8)
            policy_loss = torch.max(-a * ratio, -a * ratio.clamp(1 - config.clip, 1 + config.clip))
            policy_loss = policy_loss.mean()
            value_loss = 0.5 * (agent.value(x[index]) - ret[index]).pow(2).mean()
            entropy = dist.entropy().sum(-1).mean()
            loss = config.value_weight * value_loss
            if actor:
                loss = loss + policy_loss - config.entropy * entropy
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(agent.parameters(), config.max_grad_norm)
            optimizer.step()
            with torch.no_grad():
                kls.append(((ratio - 1) - (logp - old_logp[index])).mean().item())
        stats = {
            "policy_loss": float(policy_loss.item()),
            "value_loss": float(value_loss.item()),
            "kl": float(np.mean(kls)),
        }
        if config.target_kl is not None and stats["kl"] > config.target_kl:
            break
    return stats


def _write_curve(out: Path, rows: list[dict]) -> None:
    """``curve.csv`` and ``curve.png``: validation success and clean success against steps."""
    with open(out / "curve.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6.4, 3.6), layout="constrained")
    steps = [row["steps"] / 1e6 for row in rows]
    axis.plot(steps, [row["success"] for row in rows], label="validation success")
    axis.plot(steps, [row["clean"] for row in rows], label="validation clean success")
    axis.plot(
        steps,
        [row["train_success"] for row in rows],
        ":",
        label="training episodes (half started near the pallet)",
    )
    axis.set_xlabel("environment steps (millions)")
    axis.set_ylabel("share of runs")
    axis.set_ylim(0, 1.02)
    axis.grid(alpha=0.3)
    axis.legend(loc="lower right")
    figure.savefig(out / "curve.png", dpi=120)
    plt.close(figure)
