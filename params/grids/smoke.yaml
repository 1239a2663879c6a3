# Two quick cells to check a cluster and a tracking server end to end before a long grid
# (README "Team server and cluster"): the FNN on 2D and on 2D + depth.
name: smoke
models: [fnn]
features: [2d, 3d]
splits: [thesis]
