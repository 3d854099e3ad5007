"""Crowd simulation: ORCA, scenario generation and the batched kinematic training world."""
