"""The search: one compiled MCTS over array trees (kernels, tree, sim, rollouts), the injected parts
(rollout, leaf value, prior), the configuration and presets (`config`), the `Planner` that plays a config
(`planner`), the `AnchoredPlanner` built on it (`anchored`), and `make_planner` over both (`presets`)."""
