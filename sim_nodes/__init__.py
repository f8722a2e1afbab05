"""Plants for RL-KS: Gymnasium environments."""
