# Datasets that are not one of the thesis tasks (imported TAS datasets, the COCO-18 CSV, your own
# recordings): only what differs from the defaults in params/models/. A starting point, not tuned.
# A `common` key here is above every model's own defaults.
task: default
common:
  patience: 20
models:
  fnn:    {batch_size: 64,  epochs: 100}
  lstm1s: {batch_size: 256, epochs: 100, window: 7}
  lstm3s: {batch_size: 256, epochs: 100, window: 7}
  tslstm: {batch_size: 256, epochs: 100}
