# Thesis hyper-parameters for the control cabinet door task (CCD), Tables 6.7-6.10.
# Tables win over prose (§6.2.3 says "window size of three ... batch size of 1024",
# Table 6.9 says window 12, batch 512; §6.2.4 says dropout 0.1, Table 6.10 says 0.15).
task: ccd
common:
  seed: 0                # weights, dropout, shuffling (repeats: N or --seeds 0,1,2 train N of them)
  split_seed: 0          # which recordings are test and validation, independent of seed
  lr: 1.0e-3
  monitor: val_loss
  patience: null
  label_rule: last       # window label = its end frame's, the frame it is scored on (thesis: majority, §5.4.2)
  align: end             # windows end on the scored frame (center: offline only, with label_rule: middle)
models:
  fnn:    {batch_size: 128, epochs: 150, decay_steps: null, decay_rate: null}
  lstm1s: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.1, window: 12}
  lstm3s: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.1, window: 12}
  tslstm: {batch_size: 512, epochs: 300, decay_steps: 100000, decay_rate: 0.9, dropout: 0.15, windows: [7, 12, 20, 25]}
  # beyond the thesis: MS-TCN (Farha & Gall 2019) with the paper's values; causal: true for live use
  mstcn:  {epochs: 50, lr: 5.0e-4, stages: 4, layers: 10, channels: 64, dropout: 0.5, smooth_weight: 0.15, smooth_tau: 4, causal: false, batch_recordings: 1}
