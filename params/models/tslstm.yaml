# TS-LSTM (thesis §5.4): one 1S-LSTM per window size, trained one after another, probabilities averaged.
# Defaults: the thesis's ECH values (Table 6.5); params/hparams/<task>.yaml overrides them per task.
model: tslstm
hparams:
  epochs: 300
  batch_size: 512
  decay_steps: 100000
  decay_rate: 0.9
  dropout: 0.15
  windows: [3, 7, 12, 15]
