"""Simulator-PC: road courses, vehicle models, the camera renderer and the simulator process.

It knows nothing of reinforcement learning: it renders what a camera on the vehicle sees and
moves the vehicle by the steering command it receives, like the paper's Simulator-PC (§6.1).
"""

import gymnasium as _gym

if "rlsteer/Road-v0" not in _gym.registry:
    _gym.register(
        id="rlsteer/Road-v0", entry_point="simulator_pc.env:RoadEnv", max_episode_steps=5000
    )
