"""Learning on the stair task: PPO (rsl-rl-lib) and, later, gradient-based refinement."""
