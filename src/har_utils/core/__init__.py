"""The base every stage stands on: skeleton, feature groups, the dataset format, labels, splits, windows,
interfaces, tasks."""
