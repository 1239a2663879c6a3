# A first grid to try the machinery in about a minute (README "Daily use"): two models x two
# feature sets on the thesis split. `--grid thesis` runs the thesis's full ablation (19 cells).
name: first
models: [fnn, lstm1s]
features: [2d, 3d]
splits: [thesis]
