# 1S-LSTM (thesis §5.4): one LSTM over end-aligned windows of all features; har_utils.models.nets.LSTM1S.
# Defaults: the thesis's ECH values (Table 6.3); params/hparams/<task>.yaml overrides them per task.
model: lstm1s
hparams:
  epochs: 300
  batch_size: 512
  decay_steps: 100000
  decay_rate: 0.9
  dropout: 0.15
  window: 3
