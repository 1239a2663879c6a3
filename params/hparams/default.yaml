# Hyper-parameters for datasets that are not one of the thesis tasks (imported TAS
# datasets, the COCO-18 CSV, your own recordings). A starting point, not tuned.
task: default
common:
  seed: 0                # weights, dropout, shuffling (repeats: N or --seeds 0,1,2 train N of them)
  split_seed: 0          # which recordings are test and validation, independent of seed
  lr: 1.0e-3
  monitor: val_loss
  patience: 20
  label_rule: last       # window label = its end frame's, the frame it is scored on (thesis: majority, §5.4.2)
  align: end             # windows end on the scored frame (center: offline only, with label_rule: middle)
models:
  fnn:    {batch_size: 64,  epochs: 100, decay_steps: null, decay_rate: null}
  lstm1s: {batch_size: 256, epochs: 100, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, window: 7}
  lstm3s: {batch_size: 256, epochs: 100, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, window: 7}
  tslstm: {batch_size: 256, epochs: 100, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, windows: [3, 7, 12, 15]}
  # beyond the thesis: MS-TCN (Farha & Gall 2019) with the paper's values; causal: true for live use
  mstcn:  {epochs: 50, lr: 5.0e-4, stages: 4, layers: 10, channels: 64, dropout: 0.5, smooth_weight: 0.15, smooth_tau: 4, causal: false, batch_recordings: 1}
