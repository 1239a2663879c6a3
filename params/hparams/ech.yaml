# Thesis hyper-parameters for the elevator cabin hanger task (ECH), Tables 6.2-6.5.
# Where the thesis's prose and its tables disagree, the tables win: e.g. §6.1.4 says
# "dropout 0.1 and batch size 1024" for the TS-LSTM, Table 6.5 says 512 and 0.15.
# lr is Adam's initial learning rate; decay_steps/decay_rate are Keras' ExponentialDecay
# (lr * rate ** (step / decay_steps), per optimiser step; null = constant).
task: ech
common:
  seed: 0                # weights, dropout, shuffling (repeats: N or --seeds 0,1,2 train N of them)
  split_seed: 0          # which recordings are test and validation, independent of seed
  lr: 1.0e-3
  monitor: val_loss      # we keep the epoch best on validation loss (ModelCheckpoint save_best_only +
                         # restore_best_weights). Keras by default keeps the LAST epoch's weights, and the
                         # thesis kept its final epoch; the best-on-validation choice avoids an over-fitted
                         # final epoch and never looks at the test recording
  patience: null         # early stopping off, as in the thesis
  label_rule: last       # window label = its end frame's, the frame it is scored on (thesis: majority, §5.4.2)
  align: end             # windows end on the scored frame (center: offline only, with label_rule: middle)
models:
  fnn:    {batch_size: 32,  epochs: 300, decay_steps: null, decay_rate: null}
  lstm1s: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, window: 3}
  lstm3s: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, window: 3}
  tslstm: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, windows: [3, 7, 12, 15]}
  # beyond the thesis: MS-TCN (Farha & Gall 2019) with the paper's values; causal: true for live use
  mstcn:  {epochs: 50, lr: 5.0e-4, stages: 4, layers: 10, channels: 64, dropout: 0.5, smooth_weight: 0.15, smooth_tau: 4, causal: false, batch_recordings: 1}
