# 3S-LSTM (thesis §5.4): one LSTM stream per feature group (needs two groups at least), stream
# probabilities added, then Dense(C); har_utils.models.nets.LSTM3S.
# Defaults: the thesis's ECH values (Table 6.4); params/hparams/<task>.yaml overrides them per task.
model: lstm3s
hparams:
  epochs: 300
  batch_size: 512
  decay_steps: 100000
  decay_rate: 0.9
  dropout: 0.15
  window: 3
