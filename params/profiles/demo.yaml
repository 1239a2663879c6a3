# The demo's schedules: every cell is trained 3 times (repeats: 3 in params/grids/thesis.yaml), so
# each training gets about a third of the quick profile's epochs to keep `make demo` near its
# former wall time (target < 15 min on 2 cores). Same architectures, windows and batch sizes.
description: demo schedules (quick / 3 epochs, early stopping; the thesis grid trains 3 seeds per cell)
common:
  patience: 4
models:
  fnn:    {epochs: 10}
  lstm1s: {epochs: 14}
  lstm3s: {epochs: 14}
  tslstm: {epochs: 10}
  mstcn:  {epochs: 4}
