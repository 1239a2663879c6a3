"""Predictions to numbers and pictures: metrics, segments, task-order decoding, figures, importance."""
