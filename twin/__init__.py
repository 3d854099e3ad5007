"""Crowd-navigation digital twin: training world, MuJoCo twin, perception and evaluation."""
