"""The detector of eq. 2 (global, eye-to-hand) and eq. 5 (attention, eye-in-hand): network,
training targets, data, the loaded model and its training loop."""
