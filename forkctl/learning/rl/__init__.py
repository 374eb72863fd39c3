"""Reinforcement learning on the batch simulator: PPO from the pallet's pose.

- ``forkctl.learning.rl.policy``: the trained actor as a ``Policy`` (numpy only);
- ``forkctl.learning.rl.ppo``: the trainer (torch and Gymnasium), ``forkctl rl train``.
"""
