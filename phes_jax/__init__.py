"""phes_jax: goal-conditioned DDPG + HER / PHES on MJX Fetch tasks, fused in one jitted scan."""
