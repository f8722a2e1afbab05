"""Knee-impedance tuning, ROS-free: the task's rules (`task`), the per-phase learner (`learner`)
and the one tuning loop that experiments, sessions, replays and the tuner node drive (`loop`).

Import the submodules directly; this package imports nothing itself, so `task` stays cheap for a
plant that only needs the rules.
"""
