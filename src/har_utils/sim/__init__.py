"""The thesis-task simulator: simulated datasets and the synthetic RGB-D scene it renders."""
