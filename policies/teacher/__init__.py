"""The Q-Score-Matching diffusion teacher: schedule and samplers, networks, losses, policy wrapper."""
