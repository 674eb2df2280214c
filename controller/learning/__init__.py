"""Learning on the robot: the reward, the frame replay, the numpy DQN learner, the learning
core (updates, shadow evaluation, model swaps) and the threaded runtime beside the control loop."""
