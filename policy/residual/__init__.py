"""The residual policy (eq. 8): its observation, methods, network, reward (eq. 13), curriculum
(eq. 14), Gymnasium environment, SAC agent and classroom training."""
