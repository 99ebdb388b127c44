"""Training: imitation (train.imitate), PPO (train.ppo), the search loop (train.search_loop).

The single-agent Gymnasium view PPO trains in is `from train.single_agent import SingleAgentMAPFEnv`
(importing it registers the id "MAPFSingleAgent-v0"). Nothing is imported here, so each script pays only
for what it uses.
"""
