"""Frames to per-frame features: pose backends, object backends, depth per joint, operator choice, extraction."""
