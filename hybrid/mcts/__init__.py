"""The search: one compiled MCTS over array trees (kernels, tree, sim, rollouts), the injected parts
(rollout, leaf value, prior), the configuration and presets, and the `Planner` that plays it."""
