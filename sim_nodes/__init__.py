"""Plants for RL-KS as Gymnasium environments; importing this package registers them.

- ``sim_nodes/WindyGridworld-v0``: the paper's windy gridworld (`sim_nodes.gridworld`).
- ``sim_nodes/ContinuousCartPole-v0``: cart-pole with a continuous force (`sim_nodes.cartpole`).
"""

import gymnasium

gymnasium.register(id="sim_nodes/WindyGridworld-v0",
                   entry_point="sim_nodes.gridworld:WindyGridworldEnv")
gymnasium.register(id="sim_nodes/ContinuousCartPole-v0",
                   entry_point="sim_nodes.cartpole:ContinuousCartPoleEnv")
