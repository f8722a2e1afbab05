"""Tasks: a plant and the rules of what is asked of it. Importing this package registers the
Gymnasium environment ``rlks_ros/ProsthesisTuning-v0`` (`rlks_ros.tasks.prosthesis`)."""

import gymnasium

gymnasium.register(id="rlks_ros/ProsthesisTuning-v0",
                   entry_point="rlks_ros.tasks.prosthesis:ProsthesisTuningEnv")
